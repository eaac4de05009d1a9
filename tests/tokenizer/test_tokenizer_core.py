"""Round trips, decode validity on crafted bad sequences, fit options, out-of-range reporting."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from fasttok.errors import InputError, TokenizerError
from fasttok.testing.data import walk_chunks
from fasttok.tokenizer import FastTokenizer


@settings(max_examples=60, deadline=None)
@given(
    st.tuples(st.integers(1, 5), st.integers(1, 12), st.integers(1, 8)).flatmap(
        lambda shape: arrays(np.float64, shape, elements=st.floats(-1, 1))
    )
)
def test_roundtrip_within_quantization_error(x):
    tok = FastTokenizer.load("fast-plus")
    n, h, d = x.shape
    ids = tok.encode(x)
    res = tok.decode(ids, horizon=h, action_dim=d)
    assert res.valid.all()
    np.testing.assert_array_equal(res.coefficients, tok.quantize(x))
    # orthonormal DCT: the action error's norm equals the coefficient error's (≤ 0.5/scale each)
    err = np.linalg.norm((res.actions - x).reshape(n, -1), axis=1)
    assert (err <= 0.5 / tok.scale * np.sqrt(h * d) + 1e-9).all()


def _id_of_bytes(tok: FastTokenizer, raw: bytes) -> int:
    return tok.id_bytes().index(raw)


def test_decode_flags_crafted_bad_sequences(fast_plus):
    tok = fast_plus
    x = walk_chunks(np.random.default_rng(1), 1, 6, 4)
    good = tok.encode(x)[0]
    lead = _id_of_bytes(tok, b"\xc5")  # a lone lead byte of a 2-byte character
    cont = _id_of_bytes(tok, b"\x80")  # a lone continuation byte
    ascii_id = _id_of_bytes(tok, b"!")  # '!' = code 33 → q = -321, far outside [-24, 24] at H=6
    seqs = [
        good,  # valid
        good[:-1],  # truncated
        [cont] + good,  # lone continuation byte in front
        good[:-1] + [lead],  # ends in a partial multi-byte character
        [lead, ascii_id] + good,  # lead byte followed by ASCII → U+FFFD
    ]
    # swap the last token for '!' (same C_v) → right length, coefficient out of range
    last_cv = tok.capacity_per_id()[good[-1]]
    if last_cv == 1:
        seqs.append(good[:-1] + [ascii_id])
    res = tok.decode(seqs, horizon=6, action_dim=4)
    assert res.valid.tolist() == [True] + [False] * (len(seqs) - 1)
    assert (res.actions[1:] == 0).all()  # documented fallback: zeros
    assert all(r is not None for r in res.reasons[1:])
    assert "expected 24" in res.reasons[1] and "expected 24" in res.reasons[4]  # wrong lengths
    if last_cv == 1:  # the partial character replaces one whole character: right length, but U+FFFD
        assert "U+FFFD" in res.reasons[3]
        assert "outside the tokenizer's range" in res.reasons[5]


def test_decode_needs_shape(fast_plus):
    with pytest.raises(InputError, match="horizon"):
        fast_plus.decode([[1, 2, 3]])


def test_encode_counts_and_clamps_out_of_range(fast_plus):
    x = np.full((2, 6, 4), 0.0)
    x[0, :, 0] = 5.0  # not normalized: DC coefficient far above √H
    ids, rep = fast_plus.encode_with_report(x)
    assert rep.above_max == 1 and rep.clamped_chunks == 1
    assert fast_plus.decode(ids, horizon=6, action_dim=4).valid.all()
    with pytest.raises(InputError, match="outside the tokenizer's range"):
        fast_plus.encode(x, out_of_range="error")


def test_encode_rejects_nan(fast_plus):
    x = np.zeros((1, 6, 4))
    x[0, 2, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        fast_plus.encode(x)


def test_surrogate_codes_are_refused():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (50, 64, 2))
    with pytest.raises(InputError, match="surrogate"):
        FastTokenizer.fit(x, vocab_size=300, scale=20000, code_start="data")
    with pytest.raises(InputError, match="block of letters"):
        FastTokenizer.fit(x, vocab_size=300, scale=20000)
    with pytest.raises(InputError, match="scale"):
        FastTokenizer.fit(x, vocab_size=300, scale=0)


def test_letter_code_start_compresses_better_than_the_reference_offset():
    """Characters in a block of letters keep a chunk one regex word, so merges span it."""
    from pathlib import Path

    from fasttok.fitting import sample_chunks
    from fasttok.normalize import compute_norm_stats
    from fasttok.readers import open_source

    episodes = open_source(Path(__file__).parents[2] / "datasets/samples/metaworld-demo.npz")
    train_eps, test_eps = episodes.split(0.2, seed=0)
    norm = compute_norm_stats(train_eps)
    train = sample_chunks(train_eps, 32, norm).chunks
    test = sample_chunks(test_eps, 32, norm).chunks
    letters = FastTokenizer.fit(train, vocab_size=800)
    data = FastTokenizer.fit(train, vocab_size=800, code_start="data")
    assert data.min_token == data.min_coefficient  # the reference recipe's offset
    assert letters.min_token == letters.min_coefficient - 0x100
    assert letters.coef_range() == data.coef_range() == (data.min_token, data.max_token)
    mean = lambda t: np.mean([len(s) for s in t.encode(test)])  # noqa: E731
    assert mean(letters) < 0.9 * mean(data)
    for t in (letters, data):
        assert t.decode(t.encode(test)).valid.all()


def test_trailing_min_token_character_survives(fast_plus):
    from fasttok.tokenizer import codes_to_strings

    codes = np.array([[5, 0], [0, 7], [3, 4]])
    assert codes_to_strings(codes) == ["\x05\x00", "\x00\x07", "\x03\x04"]


def test_fit_is_deterministic_and_reports_shapes():
    rng = np.random.default_rng(5)
    a, b = walk_chunks(rng, 800, 6, 3), walk_chunks(rng, 500, 10, 3)
    t1 = FastTokenizer.fit([a, b], vocab_size=500)
    t2 = FastTokenizer.fit([a, b], vocab_size=500)
    assert t1.tokenizer_json == t2.tokenizer_json
    assert t1.time_horizon is None  # mixed shapes: no single horizon
    assert sorted(t1.config["fasttok"]["training_shapes"]) == [[6, 3], [10, 3]]
    # mixed-shape tokenizer encodes both shapes losslessly
    for c in (a[:50], b[:50]):
        h, d = c.shape[1:]
        assert t1.decode(t1.encode(c), horizon=h, action_dim=d).valid.all()


def test_reference_alphabet_adds_dead_ids_and_early_stop():
    rng = np.random.default_rng(6)
    chunks = walk_chunks(rng, 300, 4, 2)
    ref = FastTokenizer.fit(chunks, vocab_size=5000, alphabet="reference")
    byte = FastTokenizer.fit(chunks, vocab_size=5000)
    assert ref.dead_ids().size > 0
    assert byte.dead_ids().size == 0
    assert byte.vocab_size < 5000  # min_frequency stopped training early
    assert byte.config["fasttok"]["requested_vocab_size"] == 5000
    # dead ids are never emitted
    ids = np.concatenate([np.array(s) for s in ref.encode(chunks)])
    assert not np.isin(ids, ref.dead_ids()).any()


def test_load_errors(tmp_path):
    with pytest.raises(TokenizerError, match="not found"):
        FastTokenizer.load(tmp_path / "missing")
    (tmp_path / "t").mkdir()
    with pytest.raises(TokenizerError, match="tokenizer.json"):
        FastTokenizer.load(tmp_path / "t")
    src = FastTokenizer.load("fast-plus").path
    (tmp_path / "t" / "tokenizer.json").write_text((src / "tokenizer.json").read_text())
    (tmp_path / "t" / "processor_config.json").write_text("{not json")
    with pytest.raises(TokenizerError, match="not valid JSON"):
        FastTokenizer.load(tmp_path / "t")
    (tmp_path / "t" / "processor_config.json").write_text(json.dumps({"scale": 10}))
    with pytest.raises(TokenizerError, match="min_token"):
        FastTokenizer.load(tmp_path / "t")


def test_existing_path_wins_over_bundled_name(tmp_path, monkeypatch):
    tok = FastTokenizer.fit(walk_chunks(np.random.default_rng(0), 200, 4, 2), vocab_size=300)
    tok.save(tmp_path / "fast-plus")
    monkeypatch.chdir(tmp_path)
    loaded = FastTokenizer.load("fast-plus")
    assert loaded.sha256 == tok.sha256
    assert loaded.sha256 != "6507dd709287fd018882120c0071787f1f62bad9f180f1e8c5235bda1b71fa78"


def test_coef_range_rules(fast_plus):
    assert fast_plus.coef_range(6) == (-24, 24)  # round(10·√6) = round(24.49) = 24
    assert fast_plus.coef_range(50) == (-71, 71)  # round(10·√50) = round(70.71)
    tok = FastTokenizer.fit(walk_chunks(np.random.default_rng(0), 200, 4, 2), vocab_size=300)
    assert tok.coef_range(4) == tok.coef_range(100) == (tok.min_coefficient, tok.max_token)
    assert tok.min_token < tok.min_coefficient  # characters start in a block of letters


def test_min_coefficient_of_zero_is_kept(tmp_path):
    """Data whose lowest coefficient is 0: both code starts agree on the range [0, max]."""
    rng = np.random.default_rng(0)
    x = np.zeros((500, 8, 2))
    x[:] = rng.uniform(0, 1, (500, 1, 2))  # constant chunks: only the DC coefficient is non-zero
    letters = FastTokenizer.fit(x, vocab_size=300)
    data = FastTokenizer.fit(x, vocab_size=300, code_start="data")
    assert letters.min_coefficient == data.min_coefficient == 0
    assert letters.coef_range(8) == data.coef_range(8) == (0, data.max_token)
    reloaded = FastTokenizer.load(letters.save(tmp_path / "t"))
    assert reloaded.coef_range(8) == (0, data.max_token)


def test_load_never_executes_code_in_the_directory(tmp_path):
    import shutil

    d = tmp_path / "tok"
    shutil.copytree(FastTokenizer.load("fast-plus").path, d)
    marker = tmp_path / "executed"
    (d / "processing_action_tokenizer.py").write_text(f"open({str(marker)!r}, 'w').write('pwned')\n")
    cfg = json.loads((d / "processor_config.json").read_text())
    assert "auto_map" in cfg  # FAST+ advertises its remote code; we ignore it
    tok = FastTokenizer.load(d)
    tok.encode(np.zeros((1, 6, 2)))
    assert not marker.exists()
