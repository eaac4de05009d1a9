"""The statistics a LeRobot dataset carries: exact global stats per feature and per-episode stats.

Values are float32 (as stored), computed in float64; rows holding NaN/inf
are left out and counted. Units are the feature's own (robot units for actions).
"""

from __future__ import annotations

from typing import Any, Callable, Iterator

import numpy as np

from fasttok.errors import InputError

QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
"""The quantiles LeRobot v3.0 lists in stats.json, by name."""


class GlobalStats:
    """Exact count/min/max/mean/std and quantiles of one float32 feature, finite rows only.

    A thin wrapper over :class:`fasttok.normalize.RunningMoments` (the same
    moment merge as :func:`~fasttok.normalize.compute_norm_stats`), fed one
    episode at a time while the data file is written; it adds the count of
    rows left out for NaN/inf.
    """

    def __init__(self, d: int, in_memory_limit: int) -> None:
        from fasttok.normalize import RunningMoments

        self.d = d
        self.acc = RunningMoments(in_memory_limit)
        self.limit = in_memory_limit
        self.dropped_rows = 0

    @property
    def count(self) -> int:
        return self.acc.count

    def add(self, a32: np.ndarray) -> None:
        a = a32.astype(np.float64)
        ok = np.isfinite(a).all(axis=1)
        if not ok.all():
            self.dropped_rows += int((~ok).sum())
            a = a[ok]
        self.acc.add(a)

    def result(self, factory: Callable[[], Iterator[np.ndarray]], source: str) -> dict[str, Any]:
        """The stats entry; ``factory`` re-yields the (T, d) float32 values when quantiles must be streamed."""
        from fasttok.normalize import DEFAULT_GATHER_LIMIT

        if self.acc.count == 0:
            raise InputError(f"{source}: no finite values to write")

        def as64() -> Iterator[np.ndarray]:
            for a in factory():
                yield a.astype(np.float64)

        qs = self.acc.quantiles(
            as64, tuple(QUANTILES.values()), gather_limit=max(DEFAULT_GATHER_LIMIT, self.limit // 8)
        )
        assert self.acc.lo is not None and self.acc.hi is not None and self.acc.mean is not None  # count > 0
        out: dict[str, list] = {
            "min": self.acc.lo.tolist(),
            "max": self.acc.hi.tolist(),
            "mean": self.acc.mean.tolist(),
            "std": self.acc.std.tolist(),
            "count": [int(self.acc.count)],
        }
        for name, q in zip(QUANTILES, qs):
            out[name] = np.asarray(q, dtype=np.float64).tolist()
        return out


def episode_stats(a32: np.ndarray, quantiles: bool) -> dict[str, list]:
    """One episode's stats entry (LeRobot's per-episode form) of (T, d) float32 values, finite rows only.

    Without finite rows every value is NaN and the count 0; ``quantiles`` adds q01…q99.
    """
    a = a32.astype(np.float64)
    if a.ndim == 1:
        a = a[:, None]
    d = a.shape[1]
    a = a[np.isfinite(a).all(axis=1)]
    if a.shape[0] == 0:
        nan = [float("nan")] * d
        out: dict[str, list] = {"min": nan, "max": nan, "mean": nan, "std": nan, "count": [0]}
        if quantiles:
            out.update({k: nan for k in QUANTILES})
        return out
    out = {
        "min": a.min(axis=0).tolist(),
        "max": a.max(axis=0).tolist(),
        "mean": a.mean(axis=0).tolist(),
        "std": a.std(axis=0).tolist(),
        "count": [int(a.shape[0])],
    }
    if quantiles:
        qs = np.quantile(a, list(QUANTILES.values()), axis=0)
        out.update({k: q.tolist() for k, q in zip(QUANTILES, qs)})
    return out
