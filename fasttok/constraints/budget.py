"""What ``build-dp`` builds for: the chunk length m (steps), the action dimension d, the token budget B.

:class:`BudgetRequest` holds what was asked (validated when made, before any
work); :func:`resolve_budget` turns it into a :class:`BudgetSpec`, the one rule:

* m: ``steps``, else ``horizon`` at the rate (``fps``, else the source's),
  else the tokenizer's ``time_horizon`` (a warning when the tokenizer recorded
  another rate than the source's); ``steps`` and ``horizon`` must agree.
* d: ``action_dim``, else the tokenizer's, else the source's.
* B: exactly one of ``B``; ``auto_B`` (the smallest B covering that share of
  the real chunks measured by ``measure(m, d)``); a latency profile, which
  needs the control period Δt (seconds): ``control_period``, else 1/rate,
  else 1/the rate recorded in the tokenizer (see
  :func:`fasttok.constraints.latency.choose_B`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from fasttok.constraints.latency import LatencyChoice, LatencyProfile, choose_B, parse_duration
from fasttok.errors import InputError
from fasttok.horizon import parse_horizon


def _nothing(_msg: str) -> None:
    return None


@dataclass(frozen=True)
class BudgetRequest:
    """The options that fix (m, d, B): validated on construction (one line, exit 2, before any work).

    ``fps`` in Hz; ``control_period``/``external_latency`` as durations
    (``66.7ms``); ``has_coverage``: a coverage source will be measured.
    """

    B: int | None = None
    auto_B: float | None = None
    latency_profile: Path | None = None
    horizon: str | None = None
    steps: int | None = None
    fps: float | None = None
    action_dim: int | None = None
    control_period: str | None = None
    external_latency: str = "0ms"
    has_coverage: bool = False

    def __post_init__(self) -> None:
        chosen = [name for name, v in (("--B", self.B), ("--auto-B", self.auto_B),
                                       ("--latency-profile", self.latency_profile)) if v is not None]
        if len(chosen) != 1:
            raise InputError(
                "give exactly one of --B, --auto-B, --latency-profile" + (f" (got {', '.join(chosen)})" if chosen else ""),
                hint="e.g. --B 20, or --auto-B 0.99 --coverage DATA",
            )
        if self.auto_B is not None and not 0.0 < self.auto_B <= 1.0:
            raise InputError(f"--auto-B is a share of chunks in (0, 1], got {self.auto_B:g}", hint="e.g. --auto-B 0.99")
        if self.auto_B is not None and not self.has_coverage:
            raise InputError("--auto-B needs --coverage SOURCE (the real chunks whose lengths it covers)")
        if self.B is not None and self.B <= 0:
            raise InputError(f"--B must be positive, got {self.B}")
        if self.steps is not None and self.steps <= 0:
            raise InputError(f"--steps must be positive, got {self.steps}")
        if self.action_dim is not None and self.action_dim <= 0:
            raise InputError(f"--action-dim must be positive, got {self.action_dim}")

    def load_profile(self) -> LatencyProfile | None:
        """The latency profile, read and validated (None without one)."""
        return LatencyProfile.load(self.latency_profile) if self.latency_profile is not None else None


@dataclass(frozen=True)
class BudgetSpec:
    """The resolved (m, d, B): m in steps, d dimensions, B tokens; ``B_source`` says where B came from.

    ``coverage``: the report ``measure(m, d)`` returned (None without a
    source); ``latency``: the latency choice when a profile set B.
    ``manifest_extra``: what the tables' manifest records about the choice.
    """

    m: int
    horizon_text: str
    d: int
    B: int
    B_source: str
    coverage: Any = None
    latency: LatencyChoice | None = None
    manifest_extra: dict[str, Any] = field(default_factory=dict)

    def coverage_warning(self) -> str | None:
        """A warning when a given or latency-chosen B covers under 99 % of the measured chunks."""
        if self.coverage is None or self.B_source.startswith("--auto-B"):
            return None
        share = self.coverage.share(self.B)
        if share >= 0.99:
            return None
        which = "latency-chosen" if self.latency is not None else "given"
        return (f"the {which} B = {self.B} covers only {share:.2%} of the real chunks (< 99 %): "
                f"{self.coverage.smallest_B(0.99)} tokens would cover 99 %; the rest must be decoded shorter "
                "than their canonical encoding")


def resolve_budget(
    request: BudgetRequest,
    tok: Any,
    *,
    source_fps: float | None = None,
    source_dim: int | None = None,
    measure: Callable[[int, int], Any] | None = None,
    profile: LatencyProfile | None = None,
    on_warning: Callable[[str], None] = _nothing,
    on_info: Callable[[str], None] = _nothing,
) -> BudgetSpec:
    """(m, d, B) from ``request``, the tokenizer and the source (its rate in Hz, its dimension); see the module docstring.

    ``measure(m, d)`` measures the coverage source (a
    :class:`~fasttok.constraints.coverage.CoverageReport`), called once m and d are known;
    ``profile``: the request's profile when already loaded.
    """
    rate = request.fps if request.fps is not None else source_fps
    tok_fps = (tok.config.get("fasttok") or {}).get("fps")
    m, horizon_text = _chunk_length(request, tok, rate, tok_fps, on_warning)
    if request.action_dim is not None:
        d = int(request.action_dim)
    elif tok.action_dim is not None:
        d = int(tok.action_dim)
    elif source_dim is not None:
        d = int(source_dim)
    else:
        raise InputError("the action dimension is unknown", hint="pass --action-dim D")
    report = measure(m, d) if measure is not None else None

    extra: dict[str, Any] = {}
    latency = None
    if request.B is not None:
        budget, how = int(request.B), "--B"
    elif request.auto_B is not None:
        if report is None:
            raise InputError("--auto-B needs --coverage SOURCE (the real chunks whose lengths it covers)")
        budget, how = report.smallest_B(float(request.auto_B)), f"--auto-B {request.auto_B:g}"
    else:
        assert request.latency_profile is not None
        profile = profile if profile is not None else request.load_profile()
        assert profile is not None
        if request.control_period is not None:
            period_s = parse_duration(request.control_period, "--control-period")
        elif rate is not None:
            period_s = 1.0 / float(rate)
        elif tok_fps:
            period_s = 1.0 / float(tok_fps)
            on_info(f"control period 1/{float(tok_fps):g} Hz, the rate recorded in the tokenizer")
        else:
            raise InputError("--latency-profile needs the control period", hint="pass --control-period 66.7ms or --fps 15")
        eps_s = parse_duration(request.external_latency, "--external-latency")
        latency = choose_B(profile, period_s, eps_s, m)
        budget, how = latency.B, f"--latency-profile {request.latency_profile.name}"
        extra["latency"] = {**latency.to_dict(), "profile": str(request.latency_profile), "device": profile.device}
    extra["B_source"] = how
    return BudgetSpec(m=m, horizon_text=horizon_text, d=d, B=budget, B_source=how, coverage=report,
                      latency=latency, manifest_extra=extra)


def _chunk_length(request: BudgetRequest, tok: Any, rate: float | None, tok_fps: Any,
                  on_warning: Callable[[str], None]) -> tuple[int, str]:
    """m in steps and the horizon's text (see the module docstring)."""
    steps, horizon = request.steps, request.horizon
    if steps is not None and horizon is not None:
        h_from = parse_horizon(horizon).to_steps(rate)
        if h_from != steps:
            raise InputError(f"--steps {steps} and --horizon {horizon} ({h_from} steps) disagree", hint="give one")
    if steps is not None:
        return int(steps), horizon or f"{int(steps)}steps"
    if horizon is not None:
        parsed = parse_horizon(horizon)
        m = parsed.to_steps(rate)
        note = parsed.bare_steps_warning(rate)
        if note:
            on_warning(note)
        return m, horizon
    if tok.time_horizon is not None:
        m = int(tok.time_horizon)
        if tok_fps and rate and abs(float(tok_fps) - float(rate)) > 1e-6 * float(tok_fps):
            on_warning(
                f"the tokenizer's horizon of {m} steps was set at {float(tok_fps):g} Hz "
                f"({m / float(tok_fps) * 1000:g} ms), but the source runs at {float(rate):g} Hz, "
                f"where {m} steps are {m / float(rate) * 1000:g} ms; pass --horizon to choose"
            )
        return m, f"{m}steps"
    raise InputError("the chunk length is unknown", hint="pass --horizon 400ms --fps 15 or --steps 6")
