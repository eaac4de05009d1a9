"""Latency profiles and the largest token budget B that keeps a chunk in time.

Profile file (JSON, format 1)::

    {"format": 1, "kind": "fasttok-latency-profile", "unit": "ms",
     "latency_ms": {"1": 31.2, "2": 33.0, ...},   # token count L → worst observed
                                                   # end-to-end decode latency (ms),
                                                   # prefill and detokenization included
     "device": "RTX 4090", "n_trajectories": 1}

The rule (client as in the paper's appendix: the queue's head is already
executing when the prefix A_Q[0:m] is taken at tick t, so the prefix covers
ticks t … t+m−1, and a chunk arriving at tick t+m or later leaves that tick
without an action: the tick pops before the append lands)::

    δ_L + ε < m·Δt        (strictly)

where δ_L is the worst latency of any decode of at most L tokens (the running
maximum of the profile, since a constrained decode may stop early), ε the
external latency and Δt the control period; B is the largest profiled L that
satisfies it. In ticks: the chunk is first usable d_L = ⌊(δ_L + ε)/Δt⌋ + 1
ticks after t, and it is in time iff d_L ≤ m. The paper writes
d = ⌊(δ + ε)/Δt⌋ ≤ m, which admits chunks up to one period late. The only
tolerance is on the safe side: a ratio (δ_L + ε)/Δt within 1e-9 (relative)
below an integer counts as that integer, so a sum on the deadline stays late
whichever way float rounding falls (391.2 ms + 9 ms = 400.2 ms against
6 × 66.7 ms = 400.20000000000005 ms is late, not in time by 5e-14 ms).
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from fasttok.artifacts import load_json_object, write_json_atomic
from fasttok.errors import ArtifactError, InputError

LATENCY_FORMAT = 1
LATENCY_KIND = "fasttok-latency-profile"
_DURATION = re.compile(r"^\s*(?P<v>[0-9]*\.?[0-9]+(?:e[+-]?[0-9]+)?)\s*(?P<u>ms|s|sec|us)?\s*$", re.IGNORECASE)


def parse_duration(text: str | float, what: str = "duration") -> float:
    """``66.7ms``, ``0.0667s``, ``500us`` → seconds. A bare number is refused (ambiguous)."""
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        raise InputError(f"{what} needs a unit: write {text}ms or {text}s")
    m = _DURATION.match(str(text))
    if not m or m.group("u") is None:
        raise InputError(f"cannot parse {what} '{text}'", hint="write e.g. 66.7ms or 0.0667s")
    value = float(m.group("v"))
    unit = m.group("u").lower()
    return value / 1000.0 if unit == "ms" else value / 1e6 if unit == "us" else value


@dataclass
class LatencyProfile:
    """Worst observed end-to-end decode latency per token count: ``latency_ms[L]`` (ms)."""

    latency_ms: dict[int, float]
    device: str | None = None
    n_trajectories: int | None = None
    source: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": LATENCY_FORMAT,
            "kind": LATENCY_KIND,
            "unit": "ms",
            "latency_ms": {str(k): float(v) for k, v in sorted(self.latency_ms.items())},
            "device": self.device,
            "n_trajectories": self.n_trajectories,
        }

    def save(self, path: str | Path) -> None:
        write_json_atomic(path, self.to_dict())

    @classmethod
    def from_dict(cls, d: Any, where: str = "latency profile") -> "LatencyProfile":
        if not isinstance(d, dict):
            raise ArtifactError(f"{where} must hold a JSON object")
        if d.get("kind", LATENCY_KIND) != LATENCY_KIND:
            raise ArtifactError(f"{where} is a '{d.get('kind')}' file, expected '{LATENCY_KIND}'")
        if d.get("format") != LATENCY_FORMAT:
            raise ArtifactError(
                f"{where} has format {d.get('format')!r}, this fasttok reads format {LATENCY_FORMAT}",
                hint='expected {"format": 1, "kind": "fasttok-latency-profile", "unit": "ms", '
                '"latency_ms": {"1": 31.2, "2": 33.0, ...}}',
            )
        if d.get("unit", "ms") != "ms":
            raise ArtifactError(f"{where} has unit {d.get('unit')!r}; only 'ms' is supported")
        raw = d.get("latency_ms")
        if not isinstance(raw, dict) or not raw:
            raise ArtifactError(f"{where} needs a non-empty 'latency_ms' object (token count → ms)")
        table: dict[int, float] = {}
        for k, v in raw.items():
            try:
                L, ms = int(k), float(v)
            except (TypeError, ValueError):
                raise ArtifactError(f"{where}: entry {k!r}: {v!r} is not token count → milliseconds") from None
            if L < 1 or not math.isfinite(ms) or ms < 0:
                raise ArtifactError(f"{where}: entry {k!r}: {v!r} is out of range (need L ≥ 1, ms ≥ 0)")
            table[L] = ms
        return cls(latency_ms=table, device=d.get("device"), n_trajectories=d.get("n_trajectories"), source=where)

    @classmethod
    def load(cls, path: str | Path) -> "LatencyProfile":
        p = Path(path)
        if not p.is_file():
            raise InputError(f"latency profile not found: {p}")
        return cls.from_dict(load_json_object(p), where=str(p))


@dataclass
class LatencyRow:
    tokens: int
    latency_ms: float
    worst_ms: float
    """running maximum over token counts ≤ ``tokens``."""
    total_ms: float
    """worst_ms + external latency."""
    delay_steps: int
    """⌊total / period⌋ + 1: ticks after t until the chunk is first usable (in time iff ≤ m)."""
    in_time: bool


@dataclass
class LatencyChoice:
    """The chain of numbers that chose B (all times in ms unless named _s)."""

    B: int
    horizon_steps: int
    period_s: float
    external_latency_s: float
    rows: list[LatencyRow] = field(default_factory=list)

    @property
    def row(self) -> LatencyRow:
        return next(r for r in self.rows if r.tokens == self.B)

    @property
    def deadline_ms(self) -> float:
        """m·Δt: the chunk must arrive within this many ms after the prefix is taken."""
        return self.horizon_steps * self.period_s * 1000.0

    def chain(self) -> list[str]:
        """Human lines: the rule, the budget, the step that decided B (enough digits to see each comparison)."""
        r = self.row
        nxt = next((x for x in self.rows if x.tokens > self.B), None)
        ok_total, ok_deadline = ms_pair(r.total_ms, self.deadline_ms)
        lines = [
            f"rule: delta_B + eps < m*dt, strictly (a chunk arriving at tick t+m is late: "
            "the queue's head is executing when the prefix is taken)",
            f"dt = {self.period_s * 1000:.6g} ms, eps = {self.external_latency_s * 1000:.6g} ms, m = {self.horizon_steps} "
            f"-> deadline m*dt = {self.deadline_ms:.6g} ms",
            f"B = {self.B}: worst latency {r.worst_ms:.6g} ms + eps = {ok_total} ms < {ok_deadline} ms "
            f"(usable d = {r.delay_steps} ticks after t, <= m = {self.horizon_steps})",
        ]
        if nxt is not None:
            late_total, late_deadline = ms_pair(nxt.total_ms, self.deadline_ms)
            lines.append(
                f"B = {nxt.tokens} would not be in time: {nxt.worst_ms:.6g} ms + eps = {late_total} ms, "
                f"not < {late_deadline} ms{_tolerance_note(nxt.total_ms, self.deadline_ms)} "
                f"(usable d = {nxt.delay_steps} ticks after t, > m = {self.horizon_steps})"
            )
        else:
            lines.append(f"(the profile ends at {self.B} tokens; longer decodes were not measured)")
        return lines

    def to_dict(self) -> dict[str, Any]:
        return {
            "B": self.B,
            "horizon_steps": self.horizon_steps,
            "period_s": self.period_s,
            "external_latency_s": self.external_latency_s,
            "deadline_ms": self.deadline_ms,
            "rule": "latency + external < horizon_steps * period (strictly; within 1e-9 relative counts as late)",
            "rows": [asdict(r) for r in self.rows],
            "chain": self.chain(),
        }


BOUNDARY_TOLERANCE = 1e-9
"""Relative: a ratio this close below an integer counts as the integer (late at the deadline; the safe side)."""


def delay_steps(total_s: float, period_s: float) -> int:
    """⌊total / period⌋ + 1: ticks until a chunk arriving ``total_s`` after tick t is usable.

    Arriving exactly on a tick counts as after it (that tick pops first). A
    ratio within :data:`BOUNDARY_TOLERANCE` below an integer is taken as that
    integer, so float noise can only make a chunk late, never in time.
    """
    x = total_s / period_s
    k = math.floor(x)
    if (k + 1) - x <= BOUNDARY_TOLERANCE * max(1.0, abs(x)):
        k += 1
    return int(k) + 1


def ms_pair(a_ms: float, b_ms: float) -> tuple[str, str]:
    """Two times (ms) with the same number of decimals, at least 4 and enough to tell them apart (up to 12)."""
    for digits in range(4, 13):
        sa, sb = f"{a_ms:.{digits}f}", f"{b_ms:.{digits}f}"
        if sa != sb:
            return sa, sb
    return f"{a_ms:.4f}", f"{b_ms:.4f}"


def _tolerance_note(total_ms: float, deadline_ms: float) -> str:
    return " (within the 1e-9 boundary tolerance, counted as late)" if total_ms < deadline_ms else ""


def choose_B(profile: LatencyProfile, period_s: float, external_latency_s: float, m: int) -> LatencyChoice:
    """Largest profiled token count B with δ_B + ε < m·Δt, strictly (see the module docstring).

    ``period_s`` Δt and ``external_latency_s`` ε in seconds, ``m`` in steps.
    """
    if period_s <= 0:
        raise InputError(f"the control period must be positive, got {period_s * 1000:g} ms")
    if external_latency_s < 0:
        raise InputError(f"the external latency must be ≥ 0, got {external_latency_s * 1000:g} ms")
    if m <= 0:
        raise InputError(f"the horizon must be positive, got {m}")
    rows: list[LatencyRow] = []
    worst = 0.0
    for L in sorted(profile.latency_ms):
        ms = profile.latency_ms[L]
        worst = max(worst, ms)
        total = worst + external_latency_s * 1000.0
        d = delay_steps(total / 1000.0, period_s)
        rows.append(LatencyRow(L, ms, worst, total, d, d <= m))
    ok = [r.tokens for r in rows if r.in_time]
    if not ok:
        first = rows[0]
        total, deadline = ms_pair(first.total_ms, m * period_s * 1000.0)
        raise InputError(
            f"no token budget is in time: even {first.tokens} token(s) take {total} ms with the external latency, "
            f"not < the deadline m*dt = {deadline} ms (m = {m} periods of {period_s * 1000:.6g} ms)"
            f"{_tolerance_note(first.total_ms, m * period_s * 1000.0)}",
            hint="use a longer horizon, a faster device or a smaller model",
        )
    return LatencyChoice(B=max(ok), horizon_steps=m, period_s=period_s, external_latency_s=external_latency_s, rows=rows)
