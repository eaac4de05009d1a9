"""Horizon strings: ``400ms``, ``0.4s``, ``6steps``, ``6step`` or a bare integer (steps).

A horizon is always resolved to a whole number of control steps. Seconds need
the control rate (``fps``, in Hz). A bare float such as ``0.4`` is refused,
since it is ambiguous between seconds and steps. A bare integer means steps;
:meth:`Horizon.bare_steps_warning` flags one longer than 2 s at the source's
rate (``400`` at 50 Hz is 8 s: probably ``400ms`` was meant).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from fasttok.errors import HorizonError

_PATTERN = re.compile(
    r"^\s*(?P<value>[0-9]*\.?[0-9]+(?:e[+-]?[0-9]+)?)\s*(?P<unit>ms|s|sec|steps?|)\s*$",
    re.IGNORECASE,
)
LONG_BARE_HORIZON_S = 2.0
"""A bare integer horizon longer than this (seconds) at the source's rate gets a warning."""


@dataclass(frozen=True)
class Horizon:
    """A parsed horizon: either ``steps`` or ``seconds`` is set (never both).

    ``bare``: written as a bare integer (no unit), which means steps.
    """

    text: str
    steps: int | None = None
    seconds: float | None = None
    bare: bool = False

    def to_steps(self, fps: float | None) -> int:
        """Number of control steps at ``fps`` (Hz); exact within 1e-6 relative."""
        if self.steps is not None:
            return self.steps
        assert self.seconds is not None
        if fps is None or fps <= 0:
            raise HorizonError(
                f"horizon '{self.text}' is in seconds, so it needs the control rate",
                hint="pass --fps HZ, or give the horizon in steps such as 6steps",
            )
        return seconds_to_steps(self.seconds, fps, self.text)

    def bare_steps_warning(self, fps: float | None) -> str | None:
        """For a bare integer longer than 2 s at ``fps`` (Hz): a sentence asking if ms were meant; else None."""
        if not self.bare or self.steps is None or not fps or fps <= 0:
            return None
        seconds = self.steps / fps
        if seconds <= LONG_BARE_HORIZON_S:
            return None
        return (
            f"{self.steps} steps = {seconds:.4g} s at {_fmt_hz(fps)}; did you mean {self.steps}ms? "
            f"(a bare integer is steps; write {self.steps}steps to say so)"
        )

    def describe(self, fps: float | None) -> str:
        """Human text such as ``6 steps (400 ms at 15 Hz)``."""
        steps = self.to_steps(fps)
        if fps:
            return f"{steps} steps ({_fmt_ms(steps / fps)} at {_fmt_hz(fps)})"
        return f"{steps} steps"


def _fmt_ms(seconds: float) -> str:
    ms = seconds * 1000.0
    return f"{ms:.6g} ms"


def _fmt_hz(fps: float) -> str:
    return f"{fps:.6g} Hz"


def parse_horizon(text: str | int) -> Horizon:
    """Parse a horizon string (case-insensitive, optional space before the unit)."""
    if isinstance(text, int) and not isinstance(text, bool):
        if text <= 0:
            raise HorizonError(f"horizon must be positive, got {text}")
        return Horizon(text=str(text), steps=text)
    raw = str(text)
    match = _PATTERN.match(raw)
    if not match:
        raise HorizonError(
            f"cannot parse horizon '{raw}'",
            hint="use e.g. 400ms, 0.4s, 6steps or a bare integer number of steps",
        )
    value_text, unit = match.group("value"), match.group("unit").lower()
    value = float(value_text)
    if unit in ("", "step", "steps"):
        if unit == "" and not re.fullmatch(r"[0-9]+", value_text):
            raise HorizonError(
                f"bare number '{raw}' is ambiguous",
                hint="write seconds as 0.4s or 400ms, steps as an integer or 6steps",
            )
        if value != int(value):
            raise HorizonError(f"a horizon in steps must be a whole number, got '{raw}'")
        steps = int(value)
        if steps <= 0:
            raise HorizonError(f"horizon must be positive, got '{raw}'")
        return Horizon(text=raw.strip(), steps=steps, bare=unit == "")
    seconds = value / 1000.0 if unit == "ms" else value
    if seconds <= 0:
        raise HorizonError(f"horizon must be positive, got '{raw}'")
    return Horizon(text=raw.strip(), seconds=seconds)


def seconds_to_steps(seconds: float, fps: float, text: str | None = None) -> int:
    """Convert seconds to a whole number of steps, or explain the two neighbours."""
    exact = seconds * fps
    nearest = round(exact)
    if nearest >= 1 and abs(exact - nearest) <= 1e-6 * max(1.0, exact):
        return int(nearest)
    lo, hi = max(1, math.floor(exact)), max(1, math.floor(exact)) + 1
    label = text or f"{seconds:g}s"
    raise HorizonError(
        f"{label} at {_fmt_hz(fps)} = {exact:.6g} steps; use {lo}steps ({_fmt_ms(lo / fps)}) "
        f"or {hi}steps ({_fmt_ms(hi / fps)})"
    )


def horizon_steps(text: str | int, fps: float | None) -> int:
    """Shortcut: parse ``text`` and resolve it to steps at ``fps``."""
    return parse_horizon(text).to_steps(fps)


def parse_horizon_list(text: str) -> list[Horizon]:
    """Comma-separated horizons, e.g. ``200ms,400ms,1s``."""
    parts = [p for p in str(text).split(",") if p.strip()]
    if not parts:
        raise HorizonError("no horizon given")
    return [parse_horizon(p) for p in parts]
