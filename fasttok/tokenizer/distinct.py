"""Equal chunks found with numpy: 64-bit row hashes, sorted, then verified row by row.

The encode cache encodes each distinct chunk once; a dictionary over the
chunks' strings costs about 1.5 µs per chunk in Python, more than the hashes.
:func:`distinct_rows` groups the (N, L) code rows the strings are made of
(equal rows ⇔ equal strings), exactly: rows with equal hashes are compared
element by element, and a collision between different rows returns None
(the caller then falls back to its dictionary).
"""

from __future__ import annotations

import numpy as np

_MULTIPLIERS: dict[int, np.ndarray] = {}


def row_hashes(rows: np.ndarray) -> np.ndarray:
    """(N,) uint64 hashes of (N, L) integer rows: Σ row[j] · m_j modulo 2^64, m_j fixed random odd numbers."""
    width = rows.shape[1]
    if width not in _MULTIPLIERS:
        draws = np.random.default_rng(width).integers(0, 1 << 63, width, dtype=np.uint64)
        _MULTIPLIERS[width] = np.asarray(draws * np.uint64(2) + np.uint64(1), dtype=np.uint64)
    mult = _MULTIPLIERS[width]
    return (np.asarray(rows).astype(np.uint64) * mult).sum(axis=1, dtype=np.uint64)


def distinct_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(leaders (U,), inverse (N,)) for (N, L) rows: ``leaders`` the first row of each group of equal rows
    (in ascending row order), ``inverse[k]`` the group of row k; None when two different rows share a hash."""
    rows = np.asarray(rows)
    n = len(rows)
    if n <= 1 or rows.ndim != 2:
        return np.arange(n), np.arange(n)
    h = row_hashes(rows)
    order = np.argsort(h, kind="stable")  # equal hashes: ascending row index, so a group's first is its leader
    hs = h[order]
    starts = np.concatenate(([True], hs[1:] != hs[:-1]))
    if starts.all():
        return np.arange(n), np.arange(n)
    group_sorted = np.cumsum(starts) - 1
    lead_sorted = order[np.flatnonzero(starts)][group_sorted]
    dup = ~starts
    if not (rows[order[dup]] == rows[lead_sorted[dup]]).all():
        return None
    group_of = np.empty(n, dtype=np.int64)
    group_of[order] = lead_sorted  # each row's leader (a row index)
    leaders = np.flatnonzero(group_of == np.arange(n))
    rank = np.empty(n, dtype=np.int64)
    rank[leaders] = np.arange(len(leaders))
    return leaders, rank[group_of]
