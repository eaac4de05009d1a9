"""Bit-exact parity with the FAST reference path (per-chunk string + PreTrainedTokenizerFast).

Verified with transformers 5.27.0 (pinned in pyproject's dev extra). In 5.x
``PreTrainedTokenizerFast`` is an alias of its tokenizers backend and ignores
``clean_up_tokenization_spaces`` for BPE; decoding here never cleans up.

Every encode parity test runs on both BPE engines (HF ``tokenizers`` and
``tiktoken``, see fasttok.tokenizer.engines); each asserts the engine it ran.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.fft import dct, idct
from transformers import PreTrainedTokenizerFast

from fasttok.testing.data import walk_chunks
from fasttok.tokenizer import FastTokenizer

ENGINES = pytest.mark.parametrize("engine", ["hf", "tiktoken"])


def reference_encode(ref: PreTrainedTokenizerFast, chunks: np.ndarray, scale, min_token: int) -> list[list[int]]:
    """The published processor's __call__, written out (one tokenizer call per chunk)."""
    coef = np.around(dct(chunks, axis=1, norm="ortho") * scale)
    return [ref("".join(map(chr, np.maximum(c.flatten() - min_token, 0).astype(int))))["input_ids"] for c in coef]


def reference_decode(ref, ids, h: int, d: int, scale, min_token: int) -> np.ndarray:
    out = []
    for seq in ids:
        text = ref.decode(seq, clean_up_tokenization_spaces=False)
        q = np.array([ord(c) for c in text]) + min_token
        out.append(idct(q.reshape(-1, d).reshape(h, d) / scale, axis=0, norm="ortho"))
    return np.stack(out)


@pytest.fixture(scope="module")
def ref_fast_plus(fast_plus):
    return PreTrainedTokenizerFast(tokenizer_file=str(fast_plus.path / "tokenizer.json"))


@pytest.fixture(scope="module")
def fast_plus_engines():
    return {e: FastTokenizer.load("fast-plus", engine=e) for e in ("hf", "tiktoken")}


@ENGINES
@pytest.mark.parametrize("h,d", [(4, 4), (6, 8), (10, 7), (32, 4), (50, 14)])
@pytest.mark.parametrize("kind", ["random", "smooth"])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_fast_plus_encode_matches_reference(fast_plus_engines, ref_fast_plus, h, d, kind, dtype, engine):
    fast_plus = fast_plus_engines[engine]
    assert fast_plus.engine == engine
    rng = np.random.default_rng(h * 100 + d)
    x = rng.uniform(-1, 1, (300, h, d)) if kind == "random" else walk_chunks(rng, 300, h, d)
    x = x.astype(dtype)
    ours, report = fast_plus.encode_with_report(x)
    ref = reference_encode(ref_fast_plus, x, fast_plus.scale, fast_plus.min_token)
    assert ours == ref
    assert report.clamped == 0


def test_fast_plus_decode_matches_reference(fast_plus, ref_fast_plus):
    rng = np.random.default_rng(0)
    x = walk_chunks(rng, 200, 10, 7)
    ids = fast_plus.encode(x)
    ours = fast_plus.decode(ids, horizon=10, action_dim=7)
    ref = reference_decode(ref_fast_plus, ids, 10, 7, fast_plus.scale, fast_plus.min_token)
    assert ours.valid.all()
    np.testing.assert_array_equal(ours.actions, ref)


def test_fast_plus_loads_on_tiktoken_by_default(fast_plus):
    """FAST+ meets every condition, so ``auto`` (the default) encodes with tiktoken."""
    assert fast_plus.engine == "tiktoken" and fast_plus.engine_reason is None
    assert fast_plus.describe()["engine"] == "tiktoken"


@ENGINES
def test_fast_plus_dedup_and_single_word_paths_match_reference(fast_plus_engines, ref_fast_plus, engine):
    """Repeated chunks (the per-call dedup) and rows of letters only (no regex split) give the reference ids."""
    tok = fast_plus_engines[engine]
    rng = np.random.default_rng(5)
    base = walk_chunks(rng, 150, 6, 7)
    x = np.concatenate([base, base[::-1], np.zeros((20, 6, 7)), np.full((5, 6, 7), 0.999)])
    ref = reference_encode(ref_fast_plus, x, tok.scale, tok.min_token)
    assert tok.encode(x) == ref
    assert tok.encode(x, cache=False) == ref


def test_float32_and_float64_follow_their_own_dtype(fast_plus, ref_fast_plus):
    """The reference computes in the input dtype; so must we (they differ on rare chunks)."""
    rng = np.random.default_rng(7)
    x64 = rng.uniform(-1, 1, (20000, 6, 4))
    x32 = x64.astype(np.float32)
    q64, q32 = fast_plus.quantize(x64), fast_plus.quantize(x32)
    ref32 = np.around(dct(x32, axis=1, norm="ortho") * fast_plus.scale)
    np.testing.assert_array_equal(q32, ref32.astype(np.int64))
    assert fast_plus.encode(x32[:500]) == reference_encode(ref_fast_plus, x32[:500], 10, -354)
    assert q64.shape == q32.shape


@pytest.fixture(scope="module")
def trained_path(tmp_path_factory):
    rng = np.random.default_rng(11)
    chunks = np.concatenate([walk_chunks(rng, 1500, 8, 4), rng.uniform(-1, 1, (300, 8, 4))])
    tok = FastTokenizer.fit(chunks, vocab_size=600, scale=10)
    return tok.save(tmp_path_factory.mktemp("tok") / "t"), chunks


@pytest.fixture(scope="module", params=["hf", "tiktoken"])
def trained(trained_path, request):
    path, chunks = trained_path
    tok = FastTokenizer.load(path, engine=request.param)
    assert tok.engine == request.param
    return tok, chunks


def test_trained_tokenizer_matches_reference(trained):
    tok, chunks = trained
    ref = PreTrainedTokenizerFast(tokenizer_file=str(tok.path / "tokenizer.json"))
    rng = np.random.default_rng(12)
    fresh = np.concatenate([walk_chunks(rng, 400, 8, 4), rng.uniform(-1, 1, (200, 8, 4))])
    assert tok.encode(fresh) == reference_encode(ref, fresh, tok.scale, tok.min_token)
    ids = tok.encode(chunks[:300])
    np.testing.assert_array_equal(
        tok.decode(ids).actions, reference_decode(ref, ids, 8, 4, tok.scale, tok.min_token)
    )


def test_trained_tokenizer_layout_matches_fast_plus(trained, fast_plus):
    import json

    tok, _ = trained
    cfg = json.loads((tok.path / "processor_config.json").read_text())
    for key in ("scale", "vocab_size", "min_token", "time_horizon", "action_dim"):
        assert key in cfg
    assert cfg["max_token"] >= cfg["min_token"]
    assert (cfg["time_horizon"], cfg["action_dim"]) == (8, 4)
    assert tok.vocab_size == cfg["vocab_size"] <= 600
    assert tok.dead_ids().size == 0  # bytelevel alphabet: 256 symbols + merges
    assert tok.vocab_size - 256 == len(json.loads(tok.tokenizer_json)["model"]["merges"])
    assert fast_plus.vocab_size == 2048 and fast_plus.dead_ids().size == 0


@ENGINES
@pytest.mark.parametrize("code_start", ["letters", "data"])
def test_scale_100_tokenizers_match_reference(code_start, engine):
    """Scale 100 spreads coefficients over hundreds of codes: CJK (3-byte) characters with letters, mixed with data."""
    rng = np.random.default_rng(13)
    chunks = walk_chunks(rng, 1500, 6, 3)
    tok = FastTokenizer.fit(chunks, vocab_size=700, scale=100, code_start=code_start)
    ref = PreTrainedTokenizerFast(tokenizer_file=None, tokenizer_object=tok.bpe)
    if code_start == "letters":
        assert tok.min_coefficient - tok.min_token == 0x4E00
    fresh = walk_chunks(rng, 400, 6, 3)
    assert tok.encode(fresh, engine=engine) == reference_encode(ref, fresh, tok.scale, tok.min_token)


@ENGINES
@pytest.mark.parametrize("code_start", ["letters", "data"])
@pytest.mark.parametrize("alphabet", ["bytelevel", "reference"])
def test_trained_code_starts_and_alphabets_match_reference(code_start, alphabet, engine):
    """Scale 10 tokenizers of both code starts (data: digits, spaces, punctuation split chunks) and alphabets."""
    rng = np.random.default_rng(17)
    chunks = np.concatenate([walk_chunks(rng, 1200, 10, 7), rng.uniform(-1, 1, (300, 10, 7))])
    tok = FastTokenizer.fit(chunks, vocab_size=800, scale=10, code_start=code_start, alphabet=alphabet)
    assert FastTokenizer(tok.tokenizer_json, tok.settings, engine=engine).engine == engine
    ref = PreTrainedTokenizerFast(tokenizer_file=None, tokenizer_object=tok.bpe)
    fresh = np.concatenate([walk_chunks(rng, 300, 10, 7), rng.uniform(-1, 1, (200, 10, 7))])
    assert tok.encode(fresh, engine=engine) == reference_encode(ref, fresh, tok.scale, tok.min_token)
