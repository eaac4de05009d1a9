"""Per-episode rows and their aggregates: success with a 90 % interval, progress, pauses, latency.

Units: steps are control steps (``dt`` s each, 12.5 ms on Meta-World);
times are seconds of simulated time (``*_s``); latencies are the planner's
wall-clock milliseconds (``*_ms``).

* success_ci90: the Wilson score interval at 90 % (z = 1.645) over the
  episodes (one seeded layout each) — well-behaved at 0/n and n/n, unlike
  the normal approximation;
* progress: the paper's task progress rate, the remaining time at success
  over the time limit ((limit − steps to success) / limit), 0 on failure;
* mean_steps_to_success: over successful episodes only (None without any);
* pauses / underruns / initial_wait_steps / inferences: means per episode
  (``*_total`` sums); decode_failures: a total, with its share of inferences.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np

Z90 = 1.6448536269514722


def wilson_interval(successes: int, n: int, z: float = Z90) -> tuple[float, float]:
    """(low, high) Wilson score interval of a binomial proportion; (0, 1) when n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    den = 1.0 + z * z / n
    center = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, center - half), min(1.0, center + half)


@dataclass
class EpisodeRow:
    """One episode (one task, one layout seed) under one protocol."""

    task: str
    seed: int
    success: bool
    steps: int
    steps_to_success: int | None
    time_to_success_s: float | None
    progress: float
    initial_wait_steps: int
    pauses: int
    underruns: int
    inferences: int
    decode_failures: int
    restarts: int
    late_chunks: int
    latency_ms_mean: float | None
    latency_ms_max: float | None
    tokens_per_inference: float | None
    delay_steps_mean: float | None
    perturbed_at: int | None
    latencies_ms: list[float]
    tokens: list[int]
    delays: list[int]

    def to_dict(self, with_lists: bool = False) -> dict[str, Any]:
        d = asdict(self)
        if not with_lists:
            for k in ("latencies_ms", "tokens", "delays"):
                d.pop(k)
        return d


def episode_row(task: str, seed: int, trace: Any, max_steps: int, dt: float) -> EpisodeRow:
    """An :class:`EpisodeRow` from a :class:`fasttok.sim.protocols.EpisodeTrace`."""
    lat = np.asarray(trace.latencies_ms, dtype=np.float64)
    s2s = trace.steps_to_success
    return EpisodeRow(
        task=task,
        seed=int(seed),
        success=bool(trace.success),
        steps=int(trace.steps),
        steps_to_success=s2s,
        time_to_success_s=None if s2s is None else s2s * dt,
        progress=0.0 if s2s is None else (max_steps - s2s) / max_steps,
        initial_wait_steps=int(trace.initial_wait_steps),
        pauses=int(trace.pauses),
        underruns=int(trace.underruns),
        inferences=int(trace.inferences),
        decode_failures=int(trace.decode_failures),
        restarts=int(trace.restarts),
        late_chunks=int(trace.late_chunks),
        latency_ms_mean=float(lat.mean()) if lat.size else None,
        latency_ms_max=float(lat.max()) if lat.size else None,
        tokens_per_inference=float(np.mean(trace.tokens)) if trace.tokens else None,
        delay_steps_mean=float(np.mean(trace.delays)) if trace.delays else None,
        perturbed_at=trace.perturbed_at,
        latencies_ms=[float(x) for x in trace.latencies_ms],
        tokens=[int(x) for x in trace.tokens],
        delays=[int(x) for x in trace.delays],
    )


def _mean(xs: Sequence[float]) -> float | None:
    return float(np.mean(xs)) if len(xs) else None


def aggregate(rows: Sequence[EpisodeRow]) -> dict[str, Any]:
    """The issue's summary keys (and a few more) over ``rows``; see the module docstring for units."""
    n = len(rows)
    wins = [r for r in rows if r.success]
    lo, hi = wilson_interval(len(wins), n)
    lat = np.concatenate([np.asarray(r.latencies_ms, dtype=np.float64) for r in rows]) if rows else np.zeros(0)
    tokens = [t for r in rows for t in r.tokens]
    delays = [d for r in rows for d in r.delays]
    inferences = sum(r.inferences for r in rows)
    failures = sum(r.decode_failures for r in rows)
    perturbed = [r for r in rows if r.perturbed_at is not None]
    return {
        "episodes": n,
        "successes": len(wins),
        "success_rate": len(wins) / n if n else 0.0,
        "success_ci90": [lo, hi],
        "progress_rate": _mean([r.progress for r in rows]) or 0.0,
        "mean_steps_to_success": _mean([r.steps_to_success for r in wins]),
        "mean_time_to_success_s": _mean([r.time_to_success_s for r in wins]),
        "pauses": _mean([r.pauses for r in rows]) or 0.0,
        "pauses_total": sum(r.pauses for r in rows),
        "underruns": _mean([r.underruns for r in rows]) or 0.0,
        "underruns_total": sum(r.underruns for r in rows),
        "initial_wait_steps": _mean([r.initial_wait_steps for r in rows]) or 0.0,
        "inferences": _mean([r.inferences for r in rows]) or 0.0,
        "inferences_total": inferences,
        "decode_failures": failures,
        "decode_failure_rate": failures / inferences if inferences else 0.0,
        "restarts_total": sum(r.restarts for r in rows),
        "late_chunks_total": sum(r.late_chunks for r in rows),
        "tokens_per_inference": _mean(tokens),
        "delay_steps": {"mean": _mean(delays), "max": max(delays) if delays else None},
        "latency_ms": {
            "mean": float(lat.mean()) if lat.size else None,
            "p99": float(np.quantile(lat, 0.99)) if lat.size else None,
            "max": float(lat.max()) if lat.size else None,
        },
        "perturbed_episodes": len(perturbed),
    }
