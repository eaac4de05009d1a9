"""The exact constraint: every admitted sequence detokenizes, every canonical encoding is admitted."""

from __future__ import annotations

import json

import numpy as np
import pytest
from constraints_helpers import sample_sequences, trained_tokenizer
from hypothesis import HealthCheck, given, settings, strategies as st

from fasttok.constraints import ConstraintTables, Utf8RangeAutomaton, build_tables
from fasttok.errors import ArtifactError, InputError
from fasttok.testing.data import sine_chunks
from fasttok.tokenizer import FastTokenizer

POOL = [(10, 0, "bytelevel"), (100, 1, "bytelevel"), (100, 2, "reference"), (10, 3, "reference")]


def _python_accepts(data: bytes, lo: int, hi: int) -> bool:
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return all(lo <= ord(c) <= hi and ord(c) != 0xFFFD for c in text)


_chars = st.integers(0, 0x10FFFF).filter(lambda c: not 0xD800 <= c <= 0xDFFF).map(lambda c: chr(c).encode())
_pieces = st.lists(st.one_of(_chars, st.binary(min_size=1, max_size=2)), max_size=6).map(b"".join)


@settings(max_examples=150, deadline=None)
@given(lo=st.integers(0, 0x11000), width=st.integers(0, 0x20000), data=st.lists(_pieces, min_size=1, max_size=8))
def test_automaton_accepts_exactly_well_formed_in_range_utf8(lo, width, data):
    hi = lo + width
    auto = Utf8RangeAutomaton.build(lo, hi)
    for chunk in data:
        assert (auto.run(chunk) == auto.idle) == _python_accepts(chunk, lo, hi), chunk
    # compiled per-token transitions compose like the byte-level run
    nxt = auto.compile_tokens(data)
    for i, chunk in enumerate(data):
        for s in range(auto.n_states):
            assert nxt[i, s] == auto.run(chunk, s)


def test_automaton_rejects_overlongs_and_surrogates():
    auto = Utf8RangeAutomaton.build(0, 0x10FFFF)
    for bad in [b"\xc0\x80", b"\xe0\x80\x80", b"\xed\xa0\x80", b"\xf4\x90\x80\x80", b"\xef\xbf\xbd", b"\x80", b"\xc4A"]:
        assert auto.run(bad) != auto.idle, bad
    assert auto.run("ĿA€😀".encode()) == auto.idle


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    scale=st.sampled_from([10, 100]),
    tok_seed=st.integers(0, 2**20),
    alphabet=st.sampled_from(["bytelevel", "reference"]),
    m=st.integers(2, 10),
    d=st.integers(1, 4),
    slack=st.integers(0, 12),
    seed=st.integers(0, 2**31 - 1),
)
def test_sampled_sequences_always_decode(scale, tok_seed, alphabet, m, d, slack, seed):
    """A fresh random tokenizer per example (trained on random smooth data), random m, d, B."""
    tok = trained_tokenizer(scale, tok_seed, alphabet)
    rng = np.random.default_rng(seed)
    probe = build_tables(tok, B=1, horizon_steps=m, action_dim=d, allow_infeasible=True)
    B = probe.min_B() + slack
    tables = build_tables(tok, B=B, horizon_steps=m, action_dim=d)
    seqs, state, stuck = sample_sequences(tables, 300, rng)
    assert not stuck.any()
    assert tables.is_complete(state).all()
    assert max(len(s) for s in seqs) <= B
    result = tok.decode(seqs, horizon=m, action_dim=d)
    assert result.valid.all(), [r for r in result.reasons if r][:3]
    lo, hi = tok.coef_range(m)
    assert result.coefficients.min() >= lo and result.coefficients.max() <= hi

    # canonical encodings of data chunks of length <= B are admitted
    chunks = sine_chunks(rng, 200, m, d, noise=0.15)
    enc = tok.encode(chunks)
    short = [s for s in enc if len(s) <= B]
    assert tables.admits(short).all()
    long_ = [s for s in enc if len(s) > B]
    if long_:
        assert not tables.admits(long_).any()


@pytest.mark.parametrize("which", range(len(POOL)))
def test_decodable_predicts_decode_exactly(which):
    """Under the capacity-only mask many sequences fail; the automaton state predicts which, exactly."""
    tok = trained_tokenizer(*POOL[which])
    tables = build_tables(tok, B=14, horizon_steps=4, action_dim=3, mode="capacity")
    rng = np.random.default_rng(which)
    seqs, state, _ = sample_sequences(tables, 1500, rng)
    result = tok.decode(seqs, horizon=4, action_dim=3)
    np.testing.assert_array_equal(tables.decodable(state), result.valid)
    np.testing.assert_array_equal(tables.with_mode("exact").admits(seqs), result.valid)
    if tables.manifest["code_point_range"][1] >= 0x80:  # multi-byte characters: the capacity-only rule fails
        assert result.valid.mean() < 1
    # with canonical encodings mixed in, both outcomes occur and the exact replay still predicts decode
    enc = [s for s in tok.encode(sine_chunks(rng, 200, 4, 3, noise=0.1)) if len(s) <= 14]
    mixed = seqs + enc
    mixed_valid = tok.decode(mixed, horizon=4, action_dim=3).valid
    assert mixed_valid.any() and mixed_valid[len(seqs):].all()
    np.testing.assert_array_equal(tables.with_mode("exact").admits(mixed), mixed_valid)


def test_capacity_only_fails_on_fast_plus_exact_does_not():
    tok = FastTokenizer.load("fast-plus")
    tables = build_tables(tok, B=16, horizon_steps=6, action_dim=4)
    rng = np.random.default_rng(0)
    rates = {}
    for mode in ("capacity", "exact"):
        seqs, _, _ = sample_sequences(tables.with_mode(mode), 1000, rng)
        rates[mode] = 1.0 - tok.decode(seqs, horizon=6, action_dim=4).valid.mean()
    assert rates["exact"] == 0.0
    assert rates["capacity"] > 0.5


def test_exact_mask_semantics():
    tok = FastTokenizer.load("fast-plus")
    t = build_tables(tok, B=32, horizon_steps=6, action_dim=8)
    state = t.initial_state(3)
    mask = t.allowed(state)
    assert mask.shape == (3, t.vocab_size) and mask.dtype == bool
    # a lone continuation byte, an ASCII byte and an out-of-range character are never allowed first
    raw = __import__("fasttok.constraints", fromlist=["token_bytes"]).token_bytes(tok)
    for i, b in enumerate(raw):
        if b and (0x80 <= b[0] <= 0xBF or b[0] < 0x80):
            assert not mask[0, i]
    # a complete row allows nothing (EOS forced); a row that used B tokens allows nothing
    seq = tok.encode(sine_chunks(np.random.default_rng(1), 1, 6, 8))[0]
    st_ = t.initial_state(1)
    for tid in seq:
        assert t.allowed(st_)[0, tid]
        st_ = t.advance(st_, np.array([tid]), check=True)
    assert t.is_complete(st_)[0] and not t.allowed(st_).any()
    full = t.initial_state(1)
    full.step[:] = t.B
    assert not t.allowed(full).any()
    forbidden = int(np.flatnonzero(~t.allowed(t.initial_state(1))[0])[0])
    with pytest.raises(InputError, match="forbids"):
        t.advance(t.initial_state(1), np.array([forbidden]), check=True)
    with pytest.raises(InputError):
        t.advance(t.initial_state(2), np.array([0]))


def test_save_load_roundtrip_and_refusals(tmp_path):
    tok = trained_tokenizer(100, 1)
    other = trained_tokenizer(10, 0)
    t = build_tables(tok, B=12, horizon_steps=5, action_dim=3, mode="capacity")
    t.save(tmp_path / "dp")
    loaded = ConstraintTables.load(tmp_path / "dp", tokenizer=tok)
    assert loaded.mode == "capacity" and loaded.B == 12 and loaded.C == 15
    np.testing.assert_array_equal(loaded.T_DP, t.T_DP)
    np.testing.assert_array_equal(loaded.next_state, t.next_state)
    np.testing.assert_array_equal(loaded.finish, t.finish)
    assert ConstraintTables.load(tmp_path / "dp", mode="exact").mode == "exact"
    man = json.loads((tmp_path / "dp" / "manifest.json").read_text())
    for key in ("format", "B", "C", "horizon_steps", "action_dim", "vocab_size", "tokenizer_sha256", "scale",
                "min_token", "coef_range", "mode", "fasttok_version", "command_line"):
        assert key in man
    assert man["coef_range"] == list(tok.coef_range(5)) and man["tokenizer_sha256"] == tok.sha256
    with pytest.raises(ArtifactError, match="tokenizer"):
        ConstraintTables.load(tmp_path / "dp", tokenizer=other)
    with pytest.raises(ArtifactError):
        loaded.check_tokenizer(other)
    loaded.check_tokenizer(tok)
    man["format"] = 99
    (tmp_path / "dp" / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(ArtifactError, match="format"):
        ConstraintTables.load(tmp_path / "dp")
    with pytest.raises(ArtifactError):
        ConstraintTables.load(tmp_path / "missing")


def test_advance_refuses_forbidden_tokens_and_skips_inactive_rows():
    tok = FastTokenizer.load("fast-plus")
    t = build_tables(tok, B=16, horizon_steps=6, action_dim=4)
    state = t.initial_state(3)
    allowed = t.allowed(state)
    ok_id = int(np.flatnonzero(allowed[0])[0])
    bad_id = int(np.flatnonzero(~allowed[0])[0])
    with pytest.raises(InputError, match="forbids"):
        t.advance(state, np.array([ok_id, bad_id, ok_id]))
    # an inactive row's token is ignored and its state kept
    nxt = t.advance(state, np.array([ok_id, bad_id, ok_id]), active=np.array([True, False, True]))
    assert nxt.step.tolist() == [1, 0, 1] and nxt.used[1] == 0
    masked = t.masked_logits(state, np.zeros((3, t.vocab_size)))
    assert np.isneginf(masked[~allowed]).all() and (masked[allowed] == 0).all()


def test_advance_checks_only_active_rows_ids():
    """A finished row carrying EOS (= V) or −1 padding must not raise; an active row's bad id still does."""
    tok = FastTokenizer.load("fast-plus")
    t = build_tables(tok, B=16, horizon_steps=6, action_dim=4)
    state = t.initial_state(3)
    ok_id = int(np.flatnonzero(t.allowed(state)[0])[0])
    active = np.array([True, False, True])
    for filler in (t.vocab_size, -1):
        for check in (True, False):
            nxt = t.advance(state, np.array([ok_id, filler, ok_id]), active=active, check=check)
            assert nxt.step.tolist() == [1, 0, 1] and nxt.used[1] == 0 and nxt.auto[1] == 0
    with pytest.raises(InputError, match=r"got -1 in row 1"):
        t.advance(state, np.array([ok_id, -1, ok_id]), check=False)
    with pytest.raises(InputError, match=rf"got {t.vocab_size} in row 0"):
        t.advance(state, np.array([t.vocab_size, 0, ok_id]), active=active)
