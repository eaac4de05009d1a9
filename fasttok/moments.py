"""The moments pass: count, mean, variance, min and max of every action of a source, in bounded memory.

:func:`fasttok.normalize.compute_norm_stats`'s first pass. Each episode is
one block of finite rows (NaN/inf rows left out), a long one blocks of
:data:`MOMENTS_BLOCK_ROWS` rows counted from its first step; the blocks are
merged in order with Chan et al.'s update (:class:`RunningMoments`).

Parallel runs (``--workers``, Ray) compute the blocks' moments in the workers
(:func:`moment_blocks`, one :class:`MomentBlocks` per shard) and merge them
here in the source's order (:meth:`RunningMoments.add_blocks`): the blocks
and the merge order are those of one process, so the floats are the same
bit for bit for any worker count or shard layout (a shard that starts inside
a long episode starts at a multiple of :data:`MOMENTS_BLOCK_ROWS`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator

import numpy as np

from fasttok.errors import InputError

MOMENTS_BLOCK_ROWS = 1 << 18
"""The moments pass adds an episode at once, one longer than this in blocks of this many rows (steps)."""

BlockMoments = tuple  # (n rows, mean (d,), m2 (d,), min (d,), max (d,)) of one block, float64


def block_moments(a: np.ndarray) -> BlockMoments:
    """The moments of one (n, d) float64 block of finite rows, n ≥ 1 (for :meth:`RunningMoments.add_moments`)."""
    with np.errstate(over="ignore", invalid="ignore"):
        mean_b = a.mean(axis=0)
        m2_b = ((a - mean_b) ** 2).sum(axis=0)
        return int(a.shape[0]), mean_b, m2_b, a.min(axis=0), a.max(axis=0)


class RunningMoments:
    """Streaming count, mean, variance, min and max of (n, d) blocks, with the values kept while small.

    Blocks are merged with Chan et al.'s parallel update (numerically stable,
    exact for the first block). ``keep_limit``: the values (float64) are kept
    in :attr:`kept` while they number at most this many, so that small sources
    get in-memory quantiles; beyond it ``kept`` becomes None.

    Attributes: ``count`` (rows), ``mean``/``m2``/``lo``/``hi`` ((d,) float64,
    None before the first row; ``m2`` is the sum of squared deviations, in
    squared action units).
    """

    def __init__(self, keep_limit: int) -> None:
        self.count = 0
        self.mean: np.ndarray | None = None
        self.m2: np.ndarray | None = None
        self.lo: np.ndarray | None = None
        self.hi: np.ndarray | None = None
        self.kept: list[np.ndarray] | None = []
        self.kept_size = 0
        self.keep_limit = keep_limit

    def add(self, a: np.ndarray) -> None:
        """Add one (n, d) float64 block of finite rows (the caller drops NaN/inf rows)."""
        if a.shape[0] == 0:
            return
        self.add_moments(block_moments(a))
        if self.kept is not None:
            self.kept.append(a)
            self.kept_size += a.size
            if self.kept_size > self.keep_limit:
                self.kept = None

    def add_blocks(self, blocks: MomentBlocks) -> None:
        """Merge a worker's per-block moments (:func:`moment_blocks`) in their order, one block at a time:
        the same floats as this process adding those blocks itself (:attr:`kept` becomes None: the values
        stayed in the worker)."""
        self.kept = None
        for i in range(len(blocks.counts)):
            self.add_moments((int(blocks.counts[i]), blocks.mean[i], blocks.m2[i], blocks.lo[i], blocks.hi[i]))

    def add_moments(self, block: BlockMoments) -> None:
        """Merge one block's moments (:func:`block_moments`) only; :attr:`kept` is left alone.

        Merging the blocks of a source in one order gives the same floats
        whether the blocks were computed here or in other processes (an
        accumulator fed only this way has no kept values for :meth:`quantiles`).
        """
        n_b, mean_b, m2_b, lo_b, hi_b = block
        if n_b == 0:
            return
        with np.errstate(over="ignore", invalid="ignore"):  # huge values are reported by the caller
            if self.mean is None:
                self.mean, self.m2, self.lo, self.hi = mean_b, m2_b, lo_b, hi_b
            else:
                if mean_b.shape[0] != self.mean.shape[0]:
                    raise InputError(f"episodes have varying action dimension ({self.mean.shape[0]} and {mean_b.shape[0]})")
                assert self.m2 is not None and self.lo is not None and self.hi is not None  # set with mean
                total = self.count + n_b
                delta = mean_b - self.mean
                self.mean = self.mean + delta * n_b / total
                self.m2 = self.m2 + m2_b + delta**2 * self.count * n_b / total
                self.lo, self.hi = np.minimum(self.lo, lo_b), np.maximum(self.hi, hi_b)
        self.count += n_b

    @property
    def std(self) -> np.ndarray:
        """(d,) population standard deviation (ddof 0), action units."""
        if self.m2 is None:
            raise InputError("no finite actions to compute a standard deviation from")
        with np.errstate(over="ignore", invalid="ignore"):
            return np.sqrt(self.m2 / self.count)

    def quantiles(self, factory: Callable[[], Iterator[np.ndarray]], qs: tuple[float, ...], *,
                  gather_limit: int | None = None, run_pass: Callable | None = None) -> tuple[np.ndarray, ...]:
        """Exact (d,) quantiles per q: in memory if the values were kept, else
        :func:`fasttok.normalize.streamed_quantiles` over ``factory`` (``gather_limit`` None: its default)."""
        from fasttok.normalize import DEFAULT_GATHER_LIMIT, streamed_quantiles  # normalize imports this module

        if gather_limit is None:
            gather_limit = DEFAULT_GATHER_LIMIT
        if self.kept is not None:
            return tuple(np.quantile(np.concatenate(self.kept), list(qs), axis=0))
        if self.lo is None or self.hi is None:
            raise InputError("no finite actions to compute quantiles from")
        return streamed_quantiles(factory, self.count, self.lo, self.hi, tuple(qs), gather_limit=gather_limit,
                                  run_pass=run_pass)


@dataclass
class MomentBlocks:
    """The moments of consecutive blocks of finite rows, in order (a shard's share of the moments pass).

    ``counts`` (k,) int64 rows per block; ``mean``, ``m2`` (sum of squared
    deviations), ``lo``, ``hi``: (k, d) float64, one row per block (see
    :func:`block_moments`). Small to pickle: 4·d + 1 numbers per block.
    """

    counts: np.ndarray
    mean: np.ndarray
    m2: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


MomentsRunner = Callable[[int], Iterable[MomentBlocks]]
"""``run_moments(block_rows)``: the moments pass over a source's shards (in workers), one
:class:`MomentBlocks` per shard, in the source's order (``fasttok.parallel.tasks.moments_runner``)."""


def finite_rows(ep: Any) -> np.ndarray | None:
    """The finite rows of one (T, d) array as float64 (None when it has none, or is not 2-D)."""
    a = np.asarray(ep, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] == 0:
        return None
    if not np.isfinite(a).all():
        a = a[np.isfinite(a).all(axis=1)]
    return a if a.shape[0] else None


def rows_of(episodes: Any, max_rows: int) -> Iterator[np.ndarray]:
    """The (T, d) arrays of ``episodes``; from an :class:`~fasttok.episodes.Episodes`, its blocks of at most
    ``max_rows`` rows (:meth:`~fasttok.episodes.Episodes.iter_blocks`: a long episode never whole in memory)."""
    blocks = getattr(episodes, "iter_blocks", None)
    if blocks is None:
        return iter(episodes)
    return (b for _, b in blocks(max_rows))


def finite_blocks(arrays: Iterable[np.ndarray], block_rows: int = MOMENTS_BLOCK_ROWS) -> Iterator[np.ndarray]:
    """The moments pass's blocks: the finite rows of each array of ``arrays`` (episodes, or a long episode's
    blocks of ``block_rows`` rows from :func:`rows_of`), in pieces of at most ``block_rows`` rows."""
    for ep in arrays:
        a = finite_rows(ep)
        if a is not None:
            for s in range(0, len(a), block_rows):
                yield a[s : s + block_rows]


def moment_blocks(episodes: Any, block_rows: int = MOMENTS_BLOCK_ROWS) -> MomentBlocks:
    """Every block's moments over ``episodes`` (an :class:`~fasttok.episodes.Episodes`, a shard; a worker task)."""
    parts = [block_moments(a) for a in finite_blocks(rows_of(episodes, block_rows), block_rows)]
    if not parts:
        empty = np.zeros((0, 0))
        return MomentBlocks(np.zeros(0, dtype=np.int64), empty, empty, empty, empty)
    return MomentBlocks(np.array([p[0] for p in parts], dtype=np.int64),
                        *(np.stack([p[i] for p in parts]) for i in range(1, 5)))
