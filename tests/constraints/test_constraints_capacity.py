"""C_v, the paper's T_DP, the smallest feasible B, and the decoder-faithful token bytes."""

from __future__ import annotations

import numpy as np
import pytest
from constraints_helpers import trained_tokenizer
from hypothesis import given, settings, strategies as st

from fasttok.constraints import (
    InfeasibleBError,
    build_dp_table,
    build_tables,
    capacity_from_bytes,
    capacity_per_id,
    min_tokens_capacity,
    token_bytes,
)
from fasttok.testing.data import sine_chunks
from fasttok.tokenizer import FastTokenizer


@pytest.fixture(scope="module")
def fast_plus() -> FastTokenizer:
    return FastTokenizer.load("fast-plus")


def _brute_dp(values: list[int], B: int, C: int) -> np.ndarray:
    """Set-based reference: reachable capacities with at most i tokens."""
    reach = [{0}]
    for _ in range(B):
        prev = reach[-1]
        reach.append(prev | {c + v for c in prev for v in values if c + v <= C})
    out = np.zeros((B + 1, C + 1), dtype=bool)
    for i, s in enumerate(reach):
        out[i, sorted(s)] = True
    return out


@settings(max_examples=60, deadline=None)
@given(
    values=st.lists(st.integers(0, 12), min_size=1, max_size=6),
    B=st.integers(0, 8),
    C=st.integers(0, 30),
)
def test_dp_table_matches_brute_force(values, B, C):
    cv = np.array(values, dtype=np.int32)
    T = build_dp_table(cv, B, C)
    assert T.shape == (B + 1, C + 1) and T.dtype == bool
    np.testing.assert_array_equal(T, _brute_dp(values, B, C))
    smallest = min_tokens_capacity(cv, C)
    feasible_rows = np.flatnonzero(_brute_dp(values, max(B, C + 1), C)[:, C])
    assert smallest == (int(feasible_rows[0]) if feasible_rows.size else None)


def test_capacity_from_bytes_counts_non_continuation_bytes():
    raw = [b"", b"a", "é".encode(), b"\x80\x80", "ĿŀŁ".encode(), b"\xc4", "€".encode()]
    assert capacity_from_bytes(raw).tolist() == [0, 1, 1, 0, 3, 1, 1]


def test_fast_plus_cv_matches_tokenizer_and_decoder(fast_plus):
    cv = capacity_per_id(fast_plus)
    assert cv.dtype == np.int32 and cv.shape == (fast_plus.vocab_size,)
    np.testing.assert_array_equal(cv, fast_plus.capacity_per_id())
    raw = token_bytes(fast_plus)
    # what the Rust ByteLevel decoder emits for each single id, replacement applied
    texts = fast_plus.bpe.decode_batch([[i] for i in range(fast_plus.vocab_size)], skip_special_tokens=False)
    assert [b.decode("utf-8", "replace") for b in raw] == texts


def test_token_bytes_follow_the_decoder_for_mixed_entries():
    """A vocab entry mixing byte-level and other characters decodes as its whole UTF-8 (per-token fallback)."""
    from tokenizers import Tokenizer, decoders, models

    vocab = {"Ā": 0, "\x05": 1, "Ā\x05": 2, "a": 3}
    bpe = Tokenizer(models.BPE(vocab=vocab, merges=[]))
    bpe.decoder = decoders.ByteLevel()
    tok = FastTokenizer(bpe.to_str(), {"scale": 10, "min_token": 0, "max_token": 300})
    raw = token_bytes(tok)
    assert raw[:4] == [b"\x00", b"\x05", "Ā\x05".encode(), b"a"]
    for i in range(4):
        assert bpe.decode([i]) == raw[i].decode("utf-8", "replace")


@pytest.mark.parametrize("scale,seed,alphabet", [(10, 0, "bytelevel"), (100, 1, "bytelevel"), (100, 2, "reference")])
def test_cv_sum_equals_hd_on_encodings(scale, seed, alphabet):
    tok = trained_tokenizer(scale, seed, alphabet=alphabet)
    cv = capacity_per_id(tok)
    rng = np.random.default_rng(seed + 10)
    for h, d in [(8, 3), (5, 3), (12, 3)]:
        chunks = sine_chunks(rng, 300, h, d, noise=0.1)
        seqs = tok.encode(chunks)
        sums = np.array([cv[s].sum() for s in seqs])
        assert (sums == h * d).all()


def test_cv_sum_on_fast_plus_encodings(fast_plus):
    cv = capacity_per_id(fast_plus)
    rng = np.random.default_rng(3)
    chunks = sine_chunks(rng, 500, 6, 8, noise=0.2)
    seqs = fast_plus.encode(chunks)
    assert all(int(cv[s].sum()) == 48 for s in seqs)
    # FAST+ at H = 6 uses 2-byte characters only: the wide alphabet the exact constraint is for
    assert any(len(b) > 1 and b[0] >= 0xC4 for b in token_bytes(fast_plus)[:300])


def test_paper_mask_guards_negative_remainders(fast_plus):
    """A token with C_v larger than what remains is refused, never wrapped to the table's end."""
    t = build_tables(fast_plus, B=20, horizon_steps=6, action_dim=8, mode="capacity")
    state = t.initial_state(1)
    state.used[:] = t.C - 1
    mask = t.allowed(state)[0]
    assert not mask[t.C_v > 1].any()
    assert mask[t.C_v == 1].any()
    # the paper's lookup with 0-based step j: T_DP[B - j - 1, C - acc - C_v]
    state.step[:] = 5
    expect = (t.C_v <= 1) & t.T_DP[t.B - 5 - 1, np.clip(1 - t.C_v, 0, None)]
    np.testing.assert_array_equal(t.allowed(state)[0], expect)


def test_capacity_mode_complete_row_allows_only_zero_capacity_tokens(fast_plus):
    t = build_tables(fast_plus, B=20, horizon_steps=6, action_dim=8, mode="capacity")
    state = t.initial_state(1)
    state.used[:] = t.C
    state.step[:] = 3
    mask = t.allowed(state)[0]
    np.testing.assert_array_equal(mask, t.C_v == 0)
    assert t.is_complete(state)[0]
    state.step[:] = t.B
    assert not t.allowed(state).any()


def test_infeasible_B_names_the_smallest(fast_plus):
    with pytest.raises(InfeasibleBError) as exc:
        build_tables(fast_plus, B=1, horizon_steps=6, action_dim=8)
    smallest = exc.value.smallest
    assert smallest is not None and smallest > 1
    assert f"smallest feasible B is {smallest}" in str(exc.value)
    t = build_tables(fast_plus, B=smallest, horizon_steps=6, action_dim=8)
    assert t.feasible() and t.min_B() == smallest


def test_dp_table_build_is_fast():
    import time

    rng = np.random.default_rng(0)
    cv = rng.integers(0, 64, 2048).astype(np.int32)
    t0 = time.perf_counter()
    T = build_dp_table(cv, 256, 400)
    assert time.perf_counter() - t0 < 1.0
    assert T[256, 400] and T.shape == (257, 401)
