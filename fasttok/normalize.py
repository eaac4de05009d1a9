"""Exact normalization statistics over all actions of a source, in bounded memory.

The statistics object, the normalization rule (openpi's quantile rule, then
fasttok's clip to [-1, 1]) and its validation live in :mod:`fasttok.normstats`
(``NormStats`` is re-exported here), the file formats it is read from in
:mod:`fasttok.normfiles`, the ``--norm-stats`` resolver in :mod:`fasttok.normchoice`.

q01/q99 are computed *exactly* over all actions of the source (numpy's
default linear interpolation between order statistics), in bounded memory: a
source with at most ``in_memory_limit`` values is quantiled in memory; larger
ones are streamed again: a fine histogram locates the needed order statistics,
then the values inside the located bins are gathered, after further histogram
passes restricted to any bin too full to gather (see
:func:`streamed_quantiles`), so one outlier cannot pull a whole column into
memory.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Iterator

import numpy as np

from fasttok.errors import InputError
from fasttok.moments import (  # noqa: F401 - re-exported: the moments pass lives in fasttok.moments
    MOMENTS_BLOCK_ROWS,
    BlockMoments,
    MomentBlocks,
    MomentsRunner,
    RunningMoments,
    block_moments,
    finite_blocks,
    finite_rows,
    moment_blocks,
    rows_of,
)
from fasttok.normstats import EPS, NORM_FORMAT, Mode, NormStats  # noqa: F401 - re-exported

DEFAULT_GATHER_LIMIT = 1_000_000  # values (8 MB of float64) gathered per streamed-quantile pass, at least
PASS_BLOCK_ROWS = 1 << 15  # rows (of d float64) a quantile pass handles at once (episodes joined or cut)


def compute_norm_stats(
    episodes: Iterable[np.ndarray] | Callable[[], Iterator[np.ndarray]],
    mode: Mode = "quantile",
    *,
    names: list[str] | None = None,
    source: str | None = None,
    in_memory_limit: int = 8_000_000,
    gather_limit: int | None = None,
    run_pass: "PassRunner | None" = None,
    run_moments: MomentsRunner | None = None,
    what: str = "actions",
) -> NormStats:
    """Exact statistics over all actions of ``episodes`` (``what`` names the rows in messages: "states" for a
    policy's state vectors).

    ``episodes``: a re-iterable of (T_i, d) arrays (an :class:`Episodes`, a
    list) or a zero-argument factory returning a fresh iterator. Rows holding
    NaN/inf are left out. Sources of at most ``in_memory_limit`` values are
    quantiled in memory; larger ones are streamed again (usually twice) by
    :func:`streamed_quantiles`, gathering at most ``gather_limit`` values per
    pass (default ``max(1_000_000, in_memory_limit // 8)``); ``run_pass``
    runs those passes (e.g. over shards in worker processes, see
    :func:`streamed_quantiles`). ``run_moments`` runs the first pass (count,
    moments, min/max) over shards in workers (:mod:`fasttok.moments`: the
    same floats) when the source holds more than ``in_memory_limit`` values
    or does not say how many (``n_steps``); the quantile passes then stream.
    """
    if mode not in ("quantile", "zscore"):
        raise InputError(f"unknown normalization '{mode}'", hint="use quantile or zscore")
    factory = episodes if callable(episodes) and not hasattr(episodes, "__iter__") else (lambda: iter(episodes))
    rows_factory = factory
    if hasattr(episodes, "iter_blocks"):  # Episodes: a long episode in blocks, never whole in memory
        factory = lambda: rows_of(episodes, MOMENTS_BLOCK_ROWS)  # noqa: E731
        rows_factory = lambda: rows_of(episodes, PASS_BLOCK_ROWS)  # noqa: E731

    # pass 1: count, moments, min/max; keep values while small
    acc = RunningMoments(in_memory_limit)
    if run_moments is not None and not _fits(episodes, in_memory_limit):
        for part in run_moments(MOMENTS_BLOCK_ROWS):  # the workers' blocks, merged in the source's order
            acc.add_blocks(part)
    else:
        for a in finite_blocks(factory(), MOMENTS_BLOCK_ROWS):  # an episode at a time (a long one in blocks)
            acc.add(a)
    if acc.mean is None or acc.count == 0:
        raise InputError(f"no finite {what} to compute normalization statistics from")
    mean, std = acc.mean, acc.std
    if not (np.isfinite(std).all() and np.isfinite(mean).all()):
        raise InputError(
            f"{what} are too large for float64 statistics (the variance overflows)",
            hint="check the units of the source, or select other --dims",
        )
    if gather_limit is None:
        gather_limit = max(DEFAULT_GATHER_LIMIT, in_memory_limit // 8)
    q01, q99 = acc.quantiles(rows_factory, (0.01, 0.99), gather_limit=gather_limit, run_pass=run_pass)
    return NormStats(
        mode=mode, q01=np.asarray(q01), q99=np.asarray(q99), mean=mean, std=std, min=acc.lo, max=acc.hi,
        count=int(acc.count), names=names or [], source=source,
    )


def _fits(episodes: Any, limit: int) -> bool:
    """True when ``episodes`` says it holds at most ``limit`` values (then one process keeps them all)."""
    steps, dim = getattr(episodes, "n_steps", None), getattr(episodes, "action_dim", None)
    return isinstance(steps, int) and isinstance(dim, int) and steps * dim <= limit


def _numpy_ranks(count: int, q: float) -> tuple[int, int, float]:
    """The order statistics (0-based ranks) and weight numpy's linear method uses.

    Mirrors ``np.quantile(..., method="linear")``: virtual index ``(n-1)·q``,
    lower rank ``floor`` of it, upper rank one more, both clamped to ``n-1``.
    """
    v = (count - 1) * float(q)
    k = int(np.floor(v))
    if v >= count - 1:
        return count - 1, count - 1, v - k
    return k, k + 1, v - k


def _numpy_lerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """numpy's quantile interpolation, bit for bit: ``a + (b-a)·t``, or ``b - (b-a)·(1-t)`` when t >= 0.5."""
    diff = b - a
    return np.where(t >= 0.5, b - diff * (1 - t), a + diff * t)


@dataclass
class _Node:
    """Values of dimension ``j`` that fall in bin ``b`` of every level of ``chain``.

    ``chain``: ((L, w, b), ...), each level binning its members into
    ``clip(floor((x - L)/w), 0, bins-1)`` (monotone in x, so ranks carry over).
    ``ranks``: (rank inside this node, rank in the whole column) pairs.
    ``L``/``w``: the next level's binning, when this node is histogrammed.
    """

    j: int
    chain: tuple
    ranks: list
    count: int
    L: float = 0.0
    w: float = 1.0
    hist: Any = None  # (bins,) int64 counts while the node is refined, else None
    seen: int = 0
    mn: float = np.inf
    mx: float = -np.inf
    parts: list = field(default_factory=list)


def _bin(x: np.ndarray, L: float, w: float, bins: int) -> np.ndarray:
    """Bin index, shape like x (int64): ``clip(floor((x - L)/w), 0, bins-1)``; monotone non-decreasing in x."""
    with np.errstate(over="ignore", invalid="ignore"):
        t = (x - L) / w
    return np.clip(t, 0, bins - 1).astype(np.int64)


def _members(col: np.ndarray, chain: tuple, bins: int, memo: dict | None = None, j: int = -1) -> np.ndarray:
    """The values of ``col`` in every level's bin of ``chain``; ``memo`` (one block's, keyed by (j, prefix)) shares
    the levels that several nodes of dimension ``j`` have in common (a pass's nodes of one dimension are siblings)."""
    for i, (L, w, b) in enumerate(chain):
        if col.size == 0:
            break
        key = (j, chain[: i + 1])
        hit = memo.get(key) if memo is not None else None
        if hit is None:
            level = (j, chain[:i], L, w)
            bin_of = memo.get(level) if memo is not None else None
            if bin_of is None:
                bin_of = _bin(col, L, w, bins)
                if memo is not None:
                    memo[level] = bin_of
            hit = col[bin_of == b]
            if memo is not None:
                memo[key] = hit
        col = hit
    return col


def _level(lower: float, upper: float, bins: int) -> tuple[float, float]:
    """(L, w) binning [lower, upper] into ``bins`` bins; w > 0 even for a zero or overflowing span."""
    upper = max(upper, lower)
    w = upper / bins - lower / bins  # no overflow for spans near the float range
    return float(lower), float(max(w, np.finfo(np.float64).smallest_subnormal))


def streamed_quantiles(
    factory: Callable[[], Iterator[np.ndarray]],
    count: int,
    lo: np.ndarray,
    hi: np.ndarray,
    qs: tuple[float, ...],
    bins: int = 1 << 16,
    *,
    gather_limit: int = DEFAULT_GATHER_LIMIT,
    max_levels: int = 64,
    stats: dict[str, Any] | None = None,
    run_pass: PassRunner | None = None,
) -> tuple[np.ndarray, ...]:
    """Exact per-dimension quantiles of a source too large to hold, in bounded memory.

    Equal bit for bit to ``np.quantile(all_rows, q, axis=0)`` (linear method)
    over the finite rows (rows holding NaN/inf are left out, as in
    :func:`compute_norm_stats`).

    ``factory``: zero-argument callable returning a fresh iterator of (T_i, d)
    arrays; it is called once per pass and must yield the same values each time.
    ``count``: number of finite rows; ``lo``/``hi``: (d,) per-dimension min/max
    of them. ``qs``: quantiles in [0, 1]. Returns one (d,) float64 array per q.

    Method: each needed order statistic (two per q, per dimension) is located
    with a histogram of ``bins`` bins over [lo, hi]. A located bin is gathered
    (its values kept and partitioned) only while the values gathered in one
    pass stay within ``gather_limit`` (smallest bins first); a larger bin gets
    another histogram pass restricted to it, and so on, until its bins are
    small enough or hold a single distinct value (then that value is the
    answer, nothing gathered). One outlier thus costs one or two extra passes,
    not memory. Passes are shared by all dimensions and ranks; histogramming
    and gathering run in the same pass.

    Memory: at most ``gather_limit`` float64 values (8 bytes each) gathered per
    pass, plus one ``bins``-long int64 histogram (512 KiB at 2**16 bins) per
    dimension and per located bin still being refined, plus one episode. Only
    after ``max_levels`` refinements of one bin (which float64 resolution
    makes unreachable for real data) is a bin gathered regardless of size.

    ``stats``: if a dict, receives ``passes`` (int) and ``max_gathered`` (the
    most values gathered in one pass).

    ``run_pass``: how one pass reads the source, ``run_pass(gather, refine,
    bins)`` with the arguments and result of :func:`quantile_pass`; default
    one :func:`quantile_pass` over ``factory()``. Parallel runs map
    :func:`quantile_pass` over shards of the episodes and merge with
    :func:`merge_pass_results` (values concatenate, histograms and counts
    add, so the result is the same bit for bit).
    """
    scan = run_pass or (lambda g, r, b: quantile_pass(factory(), g, r, b))
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    d = lo.shape[0]
    if count <= 0:
        raise InputError("no finite actions to compute quantiles from")
    plan = [_numpy_ranks(count, q) for q in qs]
    needed = sorted({r for k0, k1, _ in plan for r in (k0, k1)})
    value: dict[tuple[int, int], float] = {}
    candidates: list[_Node] = []
    for j in range(d):
        if lo[j] == hi[j]:
            value.update({(j, r): float(lo[j]) for r in needed})
        else:
            L, w = _level(lo[j], hi[j], bins)
            candidates.append(_Node(j, (), [(r, r) for r in needed], count, L, w))
    passes = max_gathered = 0
    while candidates:
        # choose: gather the smallest nodes while the pass's total fits, refine the rest
        candidates.sort(key=lambda n: n.count)
        gather, refine, total = [], [], 0
        for node in candidates:
            if total + node.count <= gather_limit or len(node.chain) >= max_levels:
                gather.append(node)
                total += node.count
            else:
                refine.append(node)
        max_gathered = max(max_gathered, total)
        passes += 1
        got, hists = scan([(n.j, n.chain) for n in gather], [(n.j, n.chain, n.L, n.w) for n in refine], bins)
        for node, (values, seen) in zip(gather, got):
            node.parts, node.seen = [values], seen
        for node, (hist, seen, mn, mx) in zip(refine, hists):
            node.hist, node.seen, node.mn, node.mx = hist, seen, mn, mx
        got = hists = values = hist = None  # the nodes hold the arrays now, and free them when refined
        candidates = []
        for node in gather + refine:
            if node.seen != node.count:
                raise InputError(
                    f"the source yielded {node.seen} values where an earlier pass saw {node.count}",
                    hint="the episodes must be the same on every pass (a re-iterable source)",
                )
        for node in gather:
            v = np.concatenate(node.parts)
            node.parts = []
            rel = sorted({r for r, _ in node.ranks})
            v.partition(rel)
            value.update({(node.j, r_abs): float(v[r]) for r, r_abs in node.ranks})
        for node in refine:
            if node.mn == node.mx:  # a single distinct value: it is every order statistic here
                value.update({(node.j, r_abs): node.mn for _, r_abs in node.ranks})
                continue
            cum = np.cumsum(node.hist)
            children: dict[int, list] = {}
            for r, r_abs in node.ranks:
                b = int(np.searchsorted(cum, r, side="right"))
                before = int(cum[b - 1]) if b else 0
                children.setdefault(b, []).append((r - before, r_abs))
            for b, ranks in children.items():
                lower = max(node.L + b * node.w, node.mn)
                upper = min(node.L + (b + 1) * node.w, node.mx)
                L, w = _level(lower, upper, bins)
                chain = node.chain + ((node.L, node.w, b),)
                candidates.append(_Node(node.j, chain, ranks, int(node.hist[b]), L, w))
            node.hist = None
    if stats is not None:
        stats.update(passes=passes, max_gathered=max_gathered)
    out = []
    for k0, k1, t in plan:
        q0 = np.array([value[(j, k0)] for j in range(d)])
        q1 = np.array([value[(j, k1)] for j in range(d)])
        out.append(_numpy_lerp(q0, q1, t))
    return tuple(out)


_streamed_quantiles = streamed_quantiles  # the former private name

GatherSpec = tuple  # (dimension j, chain)
RefineSpec = tuple  # (dimension j, chain, L, w)
PassResult = tuple  # ([(values (k,) float64, seen)] per gather spec, [(hist (bins,) int64, seen, min, max)] per refine spec)
PassRunner = Callable[[list, list, int], PassResult]


def quantile_pass(episodes: Iterable[np.ndarray], gather: list, refine: list, bins: int) -> PassResult:
    """One pass of :func:`streamed_quantiles` over ``episodes``: the values of each gather node, the histogram of each refine node.

    ``gather``: (j, chain) per node: the values of dimension j inside the
    chain's bins are returned; ``refine``: (j, chain, L, w) per node: those
    values are histogrammed into ``bins`` bins of width w from L (plus their
    count, min and max). Rows holding NaN/inf are left out.

    The finite rows of consecutive episodes are processed in blocks of about
    :data:`PASS_BLOCK_ROWS` rows (short episodes joined, a long one cut):
    the answer does not depend on the blocking (values are selected by rank,
    histograms add), and memory is one block and its temporaries, plus the
    gathered values and the histograms.
    """
    parts: list[list[np.ndarray]] = [[] for _ in gather]
    seen_g = [0] * len(gather)
    hists = [np.zeros(bins, dtype=np.int64) for _ in refine]
    seen_r = [0] * len(refine)
    mn = [np.inf] * len(refine)
    mx = [-np.inf] * len(refine)
    for a in _row_blocks(rows_of(episodes, PASS_BLOCK_ROWS), PASS_BLOCK_ROWS):
        memo: dict = {}  # this block's bins per (dimension, level): sibling nodes bin their column once
        for k, (j, chain) in enumerate(gather):
            x = _members(a[:, j], chain, bins, memo, j)
            if x.size:
                parts[k].append(x.copy())
                seen_g[k] += x.size
        for k, (j, chain, L, w) in enumerate(refine):
            x = _members(a[:, j], chain, bins, memo, j)
            if x.size:
                hists[k] += np.bincount(_bin(x, L, w, bins), minlength=bins)
                seen_r[k] += x.size
                mn[k], mx[k] = min(mn[k], float(x.min())), max(mx[k], float(x.max()))
    got = [(np.concatenate(p) if p else np.zeros(0), s) for p, s in zip(parts, seen_g)]
    return got, list(zip(hists, seen_r, mn, mx))


def merge_pass_results(results: Iterable[PassResult]) -> PassResult:
    """The pass result over the union of the shards' episodes (exact: concatenation, sums, min, max)."""
    merged_g: list | None = None
    merged_r: list | None = None
    for got, hists in results:
        if merged_g is None:
            merged_g, merged_r = [list(g) for g in got], [list(h) for h in hists]
            continue
        assert merged_r is not None
        for m, (values, seen) in zip(merged_g, got):
            m[0], m[1] = np.concatenate((m[0], values)), m[1] + seen
        for m, (hist, seen, lo, hi) in zip(merged_r, hists):
            m[0], m[1], m[2], m[3] = m[0] + hist, m[1] + seen, min(m[2], lo), max(m[3], hi)
    return [tuple(g) for g in merged_g or []], [tuple(h) for h in merged_r or []]


def _row_blocks(episodes: Iterable[np.ndarray], rows: int) -> Iterator[np.ndarray]:
    """The finite rows of ``episodes`` ((T_i, d) arrays) in (n, d) float64 blocks of about ``rows`` rows.

    Episodes shorter than ``rows // 4`` are joined (one copy) until a block
    holds ``rows`` rows; a longer one is a block of its own, cut into views
    of at most ``rows`` rows; no block holds more than ``2·rows`` rows.
    """
    pending: list[np.ndarray] = []
    n = 0
    for ep in episodes:
        a = finite_rows(ep)
        if a is None:
            continue
        if len(a) >= rows // 4:
            if pending:
                yield np.concatenate(pending) if len(pending) > 1 else pending[0]
                pending, n = [], 0
            for s in range(0, len(a), rows):
                yield a[s : s + rows]
            continue
        pending.append(a)
        n += len(a)
        if n >= rows:
            yield np.concatenate(pending) if len(pending) > 1 else pending[0]
            pending, n = [], 0
    if pending:
        yield np.concatenate(pending) if len(pending) > 1 else pending[0]
