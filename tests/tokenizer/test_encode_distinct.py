"""The encode cache: skipped when row hashes prove every chunk distinct, exact with duplicates, lists unshared."""

from __future__ import annotations

import numpy as np

from fasttok.tokenizer import FastTokenizer
from fasttok.tokenizer.distinct import distinct_rows


def test_distinct_rows_groups_equal_rows_exactly():
    rng = np.random.default_rng(0)
    rows = rng.integers(0, 2000, (5000, 48))
    leaders, inverse = distinct_rows(rows)
    assert np.array_equal(leaders, np.arange(5000)) and np.array_equal(inverse, np.arange(5000))
    rows[4000] = rows[17]
    rows[4001] = rows[17]
    rows[30] = rows[2999]
    leaders, inverse = distinct_rows(rows)
    _, want_leaders, want_inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    assert np.array_equal(leaders, np.sort(want_leaders))
    assert np.array_equal(rows[leaders[inverse]], rows)  # every row maps to an equal leader
    assert len(set(inverse.tolist())) == len(leaders) == 4997 and leaders[inverse[4001]] == 17
    assert leaders[inverse[2999]] == 30  # the first of equal rows leads
    assert distinct_rows(rows[:0])[0].size == 0


def test_encode_with_and_without_duplicates_equals_the_uncached_encode():
    tok = FastTokenizer.load("fast-plus")
    rng = np.random.default_rng(1)
    x = np.clip(np.cumsum(rng.standard_normal((300, 6, 4)) * 0.1, axis=1), -1, 1)
    for batch in (x, np.concatenate([x, x[::7], x[:5]])):  # all distinct; then repeated chunks
        cached = tok.encode(batch)
        assert cached == tok.encode(batch, cache=False)
        assert len({id(ids) for ids in cached}) == len(cached)  # no two rows share a list
    cached[0].append(-1)  # the last batch's row 300 repeats row 0: its list is a copy
    assert cached[300] == tok.encode(x[:1])[0] != cached[0]


def test_a_hash_collision_between_different_rows_returns_none():
    from fasttok.tokenizer.distinct import row_hashes

    row_hashes(np.zeros((1, 2), dtype=np.int64))  # the multipliers of width 2
    from fasttok.tokenizer import distinct

    m0, m1 = (int(v) for v in distinct._MULTIPLIERS[2])
    wrap = lambda v: ((v + (1 << 63)) % (1 << 64)) - (1 << 63)  # noqa: E731 - as int64
    rows = np.array([[0, 0], [wrap(m1), wrap(-m0)]], dtype=np.int64)  # m0·m1 − m1·m0 ≡ 0: the same hash
    assert row_hashes(rows)[0] == row_hashes(rows)[1]
    assert distinct_rows(rows) is None
