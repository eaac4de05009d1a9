"""The encode cache: skipped when row hashes prove every chunk distinct, exact with duplicates, lists unshared."""

from __future__ import annotations

import numpy as np

from fasttok.tokenizer import FastTokenizer
from fasttok.tokenizer.bpe import rows_distinct


def test_rows_distinct_sees_equal_rows():
    rng = np.random.default_rng(0)
    rows = rng.integers(0, 2000, (5000, 48))
    assert rows_distinct(rows)
    rows[4000] = rows[17]
    assert not rows_distinct(rows)
    assert rows_distinct(rows[:1]) and rows_distinct(rows[:0])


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
