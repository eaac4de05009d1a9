"""build-dp --coverage in bounded memory: a distinct sample of encodings instead of every chunk's, same outputs."""

from __future__ import annotations

import numpy as np

from fasttok.constraints import build_tables
from fasttok.constraints.coverage import DistinctSample, check_admitted, sequence_hashes, token_lengths
from fasttok.normalize import compute_norm_stats
from fasttok.testing.data import sine_episodes
from fasttok.tokenizer import FastTokenizer


def _episodes(seed: int = 4, n: int = 30):
    return sine_episodes(np.random.default_rng(seed), n, 3, lo=20, hi=120)


def _flat(seqs: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    lengths = np.array([len(s) for s in seqs], dtype=np.int64)
    flat = np.array([t for s in seqs for t in s], dtype=np.int64)
    return flat, lengths


def test_the_bounded_report_equals_the_one_that_keeps_every_sequence():
    tok = FastTokenizer.load("fast-plus")
    eps = _episodes()
    norm = compute_norm_stats(eps)
    full = token_lengths(tok, eps, 6, norm_stats=norm, keep_sequences=True)
    bounded = token_lengths(tok, eps, 6, norm_stats=norm, distinct_sample=200_000)
    assert bounded.sequences is None and bounded.lengths is None  # nothing per chunk is kept
    assert bounded.to_dict(12) == full.to_dict(12)
    assert dict(bounded.histogram) == dict(full.histogram)
    assert full.sequences is not None and bounded.distinct is not None
    # fewer distinct encodings than the sample's size: it holds every one of them
    assert {tuple(s) for s in bounded.distinct.sequences()} == {tuple(s) for s in full.sequences}
    B = full.smallest_B(0.99)
    tables = build_tables(tok, B=B, horizon_steps=6, action_dim=3, mode="exact")
    assert check_admitted(full, tables) == check_admitted(bounded, tables) == 0
    assert bounded.not_admitted == 0


def test_a_small_sample_keeps_the_smallest_hashes_and_merges_like_one_pass():
    tok = FastTokenizer.load("fast-plus")
    eps = _episodes(seed=7, n=40)
    norm = compute_norm_stats(eps)
    full = token_lengths(tok, eps, 5, norm_stats=norm, keep_sequences=True)
    assert full.sequences is not None
    unique = sorted({tuple(s) for s in full.sequences})
    assert len(unique) > 200
    flat, lengths = _flat([list(s) for s in unique])
    by_hash = sorted(zip(sequence_hashes(flat, lengths).tolist(), unique))
    assert len({h for h, _ in by_hash}) == len(unique)  # no collision here
    want = [list(s) for _, s in by_hash[:50]]

    one = token_lengths(tok, eps, 5, norm_stats=norm, distinct_sample=50)
    assert one.distinct is not None and one.distinct.sequences() == want
    parts = [token_lengths(tok, eps[a:b], 5, norm_stats=norm, distinct_sample=50) for a, b in ((0, 13), (13, 40))]
    merged = DistinctSample(50)
    for p in parts:
        assert p.distinct is not None
        merged.merge(p.distinct)
    assert merged.sequences() == want


def test_sequence_hashes_depend_on_order_and_length_only():
    flat, lengths = _flat([[1, 2, 3], [3, 2, 1], [1, 2], [1, 2, 3], [], [0]])
    h = sequence_hashes(flat, lengths).tolist()
    assert h[0] == h[3] and len({h[0], h[1], h[2], h[4], h[5]}) == 5
    sample = DistinctSample(3)
    sample.add(flat, lengths)
    assert len(sample.sequences()) == 3
