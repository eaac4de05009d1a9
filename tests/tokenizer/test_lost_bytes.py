"""A vocab without some byte-level symbol drops that byte: encode refuses (or counts), fit never builds one."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fasttok.bytelevel import bytes_to_unicode
from fasttok.errors import InputError
from fasttok.testing.data import sine_chunks
from fasttok.tokenizer import FastTokenizer

LOST = 0x0A  # code 10 = q 0 with min_token −10: every chunk holding a zero coefficient


def _tokenizer_without_byte(tmp_path, byte: int = LOST, min_token: int = -10, max_token: int = 10):
    """A hand-built byte-level BPE (no merges) whose vocab lacks one byte's symbol, saved as a directory."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers

    symbols = [ch for b, ch in sorted(bytes_to_unicode().items()) if b != byte]
    bpe = Tokenizer(models.BPE(vocab={ch: i for i, ch in enumerate(symbols)}, merges=[]))
    bpe.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=True)
    bpe.decoder = decoders.ByteLevel()
    d = tmp_path / "tok"
    d.mkdir()
    (d / "tokenizer.json").write_text(bpe.to_str())
    (d / "processor_config.json").write_text(json.dumps({"scale": 10, "min_token": min_token, "max_token": max_token}))
    return FastTokenizer.load(d)


def test_lost_byte_is_refused_by_default(tmp_path):
    tok = _tokenizer_without_byte(tmp_path)  # loading still works
    assert tok.vocab_size == 255 and tok.coef_range() == (-10, 10)
    x = np.array([[0.1, 0.5, 0.3], [0.0, 0.5, 0.3], [0.2, 0.0, 0.0], [-0.4, 0.9, 1.0]])[:, None, :]  # (4, 1, 3)
    with pytest.raises(InputError) as err:
        tok.encode(x)
    msg = str(err.value)
    assert "2 of 4 chunk(s) lose 3 byte(s)" in msg and "0x0a" in msg and "on_lost_bytes='count'" in msg
    assert "\n" not in msg


def test_lost_bytes_are_counted_when_asked(tmp_path):
    tok = _tokenizer_without_byte(tmp_path)
    x = np.array([[0.1, 0.5, 0.3], [0.0, 0.5, 0.3], [0.2, 0.0, 0.0], [-0.4, 0.9, 1.0]])[:, None, :]
    ids, rep = tok.encode_with_report(x, on_lost_bytes="count")
    assert (rep.lost_chunks, rep.lost_bytes) == (2, 3) and rep.to_dict()["lost_chunks"] == 2
    # why it matters: the damaged rows decode to fewer than H·d coefficients
    res = tok.decode(ids, horizon=1, action_dim=3)
    assert res.valid.tolist() == [True, False, False, True]
    assert res.reasons[1] == "decodes to 2 coefficients, expected 3"
    # a batch without the missing byte reports nothing
    _, rep = tok.encode_with_report(x[[0, 3]])
    assert rep.lost_chunks == 0 and rep.lost_bytes == 0
    with pytest.raises(InputError, match="on_lost_bytes"):
        tok.encode(x, on_lost_bytes="ignore")


def test_lost_continuation_byte_is_caught_too(tmp_path):
    """A missing continuation byte keeps Σ C_v = H·d (the chunk decodes to U+FFFD instead): bytes are compared."""
    tok = _tokenizer_without_byte(tmp_path, byte=0x80, min_token=0, max_token=0x200)
    q = np.array([0x100, 0x101]).reshape(2, 1, 1)  # U+0100 = C4 80 (its 0x80 is lost), U+0101 = C4 81
    with pytest.raises(InputError, match=r"1 of 2 chunk\(s\) lose 1 byte\(s\).*0x80"):
        tok.encode_quantized(q)
    ids = tok.encode_quantized(q, on_lost_bytes="count")
    assert tok.decode(ids, horizon=1, action_dim=1).reasons[0].startswith("contains U+FFFD")


@pytest.mark.parametrize("alphabet", ["reference", "bytelevel"])
def test_fit_always_includes_the_256_byte_symbols(alphabet):
    """The scale-60, m = 8, d = 3 case: with the reference alphabet 0.6 % of chunks used to lose a byte."""
    tok = FastTokenizer.fit(sine_chunks(np.random.default_rng(0), 1500, 8, 3, noise=0.08), vocab_size=400,
                            scale=60, alphabet=alphabet)
    vocab = tok.bpe.get_vocab()
    assert all(ch in vocab for ch in bytes_to_unicode().values())
    x = sine_chunks(np.random.default_rng(5), 20000, 8, 3, noise=0.15)
    ids, rep = tok.encode_with_report(x)  # would refuse a lost byte
    assert rep.lost_chunks == 0
    assert tok.decode(ids, horizon=8, action_dim=3).valid.all()
