"""The statistics a LeRobot dataset carries: exact global stats per feature and per-episode stats.

Values are float32 (as stored), computed in float64; rows holding NaN/inf
are left out and counted. Units are the feature's own (robot units for
actions, seconds for ``timestamp``, steps for the index columns).

Global statistics are built from per-episode pieces so that they do not
depend on how the episodes were split between processes: each episode gives
its block moments (:func:`fasttok.normalize.block_moments`), merged in
episode order by :class:`GlobalStats`; the exact quantiles are computed once
every data file is written, from the written files (numpy's linear
quantiles: in memory up to ``in_memory_limit`` values, else streamed passes
over the files, see :func:`fasttok.normalize.streamed_quantiles`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from fasttok.errors import InputError
from fasttok.normalize import BlockMoments, block_moments

QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
"""The quantiles LeRobot v3.0 lists in stats.json, by name."""


def finite_block(a32: np.ndarray) -> tuple[BlockMoments | None, int]:
    """(moments of the finite rows of a (T, k) float32 block or None without any, number of rows left out)."""
    a = a32.astype(np.float64)
    ok = np.isfinite(a).all(axis=1)
    dropped = int((~ok).sum())
    if dropped:
        a = a[ok]
    return (block_moments(a) if a.shape[0] else None), dropped


class GlobalStats:
    """Exact count/min/max/mean/std and quantiles of one float32 feature, finite rows only.

    Fed one episode's :func:`finite_block` at a time, in episode order (a
    :class:`fasttok.normalize.RunningMoments` merge, the one
    :func:`~fasttok.normalize.compute_norm_stats` uses); the quantiles come
    from the values read back by :meth:`result`.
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

    def add_block(self, block: BlockMoments | None, dropped: int) -> None:
        self.dropped_rows += int(dropped)
        if block is not None:
            self.acc.add_moments(block)

    def result(self, values: Callable[[], Iterator[np.ndarray]], source: str,
               run_pass: Callable | None = None) -> dict[str, Any]:
        """The stats entry; ``values()`` yields the (n, d) float64 values (NaN rows may be included: dropped).

        ``run_pass``: a :data:`fasttok.normalize.PassRunner` (streamed passes
        run elsewhere, e.g. one task per data file); the result is the same.
        """
        from fasttok.normalize import DEFAULT_GATHER_LIMIT, streamed_quantiles

        acc = self.acc
        if acc.count == 0 or acc.lo is None or acc.hi is None or acc.mean is None:
            raise InputError(f"{source}: no finite values to write")
        qs = tuple(QUANTILES.values())
        if acc.count * self.d <= self.limit:
            parts = [a[np.isfinite(a).all(axis=1)] for a in values()]
            got = tuple(np.quantile(np.concatenate(parts), list(qs), axis=0))
        else:
            got = streamed_quantiles(values, acc.count, acc.lo, acc.hi, qs,
                                     gather_limit=max(DEFAULT_GATHER_LIMIT, self.limit // 8), run_pass=run_pass)
        out: dict[str, list] = {
            "min": acc.lo.tolist(),
            "max": acc.hi.tolist(),
            "mean": acc.mean.tolist(),
            "std": acc.std.tolist(),
            "count": [int(acc.count)],
        }
        for name, q in zip(QUANTILES, got):
            out[name] = np.asarray(q, dtype=np.float64).tolist()
        return out


def _stats_of(a: np.ndarray, quantiles: bool) -> dict[str, np.ndarray]:
    """min/max/mean/std (and the quantiles) per column of a (T, k) float64 array of finite rows, T ≥ 1."""
    out = {"min": a.min(axis=0), "max": a.max(axis=0), "mean": a.mean(axis=0), "std": a.std(axis=0)}
    if quantiles:
        out.update(zip(QUANTILES, np.quantile(a, list(QUANTILES.values()), axis=0)))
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
    got = _stats_of(a, quantiles)
    res: dict[str, list] = {k: got[k].tolist() for k in ("min", "max", "mean", "std")}
    res["count"] = [int(a.shape[0])]
    for k in QUANTILES if quantiles else ():
        res[k] = got[k].tolist()
    return res


def episode_stats_row(features: Sequence[tuple[str, np.ndarray]]) -> dict[str, list]:
    """``stats/<feature>/<stat>`` entries of one episode for every (name, (T, k) or (T,) values) pair.

    When every value is finite the features are stacked and reduced once
    (the common, fast case); otherwise each is reduced alone over its own
    finite rows (:func:`episode_stats`). Either way the same entries.
    """
    cols = [np.asarray(v, dtype=np.float64).reshape(len(v), -1) for _, v in features]
    stacked = np.concatenate(cols, axis=1)
    row: dict[str, list] = {}
    if not np.isfinite(stacked).all():
        for (name, _), c in zip(features, cols):
            for k, val in episode_stats(c, quantiles=True).items():
                row[f"stats/{name}/{k}"] = val
        return row
    got = _stats_of(stacked, True)
    t = stacked.shape[0]
    start = 0
    for (name, _), c in zip(features, cols):
        stop = start + c.shape[1]
        for k in ("min", "max", "mean", "std"):
            row[f"stats/{name}/{k}"] = got[k][start:stop].tolist()
        row[f"stats/{name}/count"] = [t]
        for k in QUANTILES:
            row[f"stats/{name}/{k}"] = got[k][start:stop].tolist()
        start = stop
    return row


def file_values(files: Sequence[Path], column: str) -> Iterator[np.ndarray]:
    """The (n, k) float64 values of one column of the data files, one row group at a time."""
    import pyarrow.parquet as pq

    from fasttok.readers.arraytools import arrow_to_2d

    for f in files:
        pf = pq.ParquetFile(f)
        for rg in range(pf.metadata.num_row_groups):
            yield arrow_to_2d(pf.read_row_group(rg, columns=[column]).column(column), column, where=str(f))


def file_quantile_pass(files: Sequence[str], column: str, gather: list, refine: list, bins: int):
    """One streamed-quantile pass over one column of some data files (a task: :func:`fasttok.normalize.quantile_pass`)."""
    from fasttok.normalize import quantile_pass

    return quantile_pass(file_values([Path(f) for f in files], column), gather, refine, bins)
