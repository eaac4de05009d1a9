"""fasttok.tokenizer as a package: the returned encode report, the deprecated alias, the typed config, the byte view."""

from __future__ import annotations

import copy
import dataclasses
import json
import pickle
import warnings

import numpy as np
import pytest

from fasttok.constraints import capacity_per_id
from fasttok.constraints.coverage import token_lengths
from fasttok.errors import InputError, TokenizerError
from fasttok.normalize import compute_norm_stats
from fasttok.stats import token_stats
from fasttok.testing.data import sine_episodes, walk_chunks
from fasttok.tokenizer import EncodeReport, FastTokenizer, TokenizerConfig
from fasttok.tokenizer.vocab import byte_roles, char_groups


def _out_of_range_batch() -> np.ndarray:
    x = np.zeros((3, 6, 4))
    x[0, :, 0] = 5.0  # not normalized: one DC coefficient far above √H
    x[2, :, 1] = -5.0  # and one far below
    return x


def test_encode_with_report_returns_the_counts_of_that_call(fast_plus):
    x = _out_of_range_batch()
    ids, rep = fast_plus.encode_with_report(x)
    assert ids == fast_plus.encode(x)
    assert isinstance(rep, EncodeReport)
    assert (rep.n_chunks, rep.n_coefficients) == (3, 72)
    assert (rep.above_max, rep.below_min, rep.clamped, rep.clamped_chunks) == (1, 1, 2, 2)
    # a later call returns its own report and leaves this one alone
    _, clean = fast_plus.encode_with_report(np.zeros((2, 6, 4)))
    assert clean.clamped == 0 and rep.clamped == 2
    q = fast_plus.quantize(x)
    ids_q, rep_q = fast_plus.encode_quantized_with_report(q)
    assert ids_q == ids and rep_q.to_dict() == rep.to_dict()
    assert fast_plus.encode_with_report(np.zeros((0, 6, 4))) == ([], EncodeReport(n_chunks=0, n_coefficients=0))


def test_last_encode_report_is_a_deprecated_alias(fast_plus):
    tok = fast_plus.with_config()
    _, rep = tok.encode_with_report(_out_of_range_batch())
    with pytest.deprecated_call(match="encode_with_report"):
        alias = tok.last_encode_report
    assert alias is rep
    with pytest.raises(InputError, match="outside the tokenizer's range"):
        tok.encode(_out_of_range_batch(), out_of_range="error")
    with pytest.deprecated_call():
        assert tok.last_encode_report.clamped == 2  # the refused call's counts, as before


def test_library_never_reads_the_deprecated_alias(fast_plus):
    """stats and coverage take the report encode returns: no DeprecationWarning reaches a caller."""
    eps = sine_episodes(np.random.default_rng(0), 4, 3)
    norm = compute_norm_stats(eps)
    tok = fast_plus.with_config(time_horizon=10, action_dim=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        stats = token_stats(tok, eps, 10, norm=norm)
        cov = token_lengths(tok, eps, 10, norm_stats=norm)
    assert stats.n_chunks > 0 and cov.n_chunks == stats.n_chunks


def test_config_is_typed_frozen_and_read_only(fast_plus):
    cfg = fast_plus.settings
    assert isinstance(cfg, TokenizerConfig)
    assert (cfg.scale, cfg.min_token, cfg.max_token, cfg.time_horizon) == (fast_plus.scale, fast_plus.min_token, None, None)
    assert cfg.min_coefficient == cfg.min_token  # FAST+ records none
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.scale = 3  # type: ignore[misc]
    with pytest.raises(TypeError):
        fast_plus.config["scale"] = 3  # type: ignore[index]
    assert fast_plus.config["scale"] == cfg.scale == cfg.raw["scale"]
    h6 = fast_plus.with_config(time_horizon=6, action_dim=8)
    assert (h6.settings.time_horizon, h6.time_horizon, h6.config["action_dim"]) == (6, 6, 8)
    assert fast_plus.time_horizon is None  # the original is untouched
    again = pickle.loads(pickle.dumps(h6))  # pickles and copies like any tokenizer (process pools, caches)
    assert again.settings == h6.settings and copy.deepcopy(h6.settings) == h6.settings
    with pytest.raises(TokenizerError, match="'time_horizon' must be a positive integer"):
        fast_plus.with_config(time_horizon=0)
    with pytest.raises(TokenizerError, match="lacks 'min_token'"):
        TokenizerConfig.from_dict({"scale": 10})
    direct = TokenizerConfig(scale=10, min_token=-5, max_token=7)
    assert direct.to_dict() == {"scale": 10, "min_token": -5, "max_token": 7, "min_coefficient": -5}
    with pytest.raises(TokenizerError, match="'scale' must be a positive number"):
        TokenizerConfig(scale=-1, min_token=0)


def test_fit_records_the_code_start_and_save_keeps_the_key_order(tmp_path):
    tok = FastTokenizer.fit(walk_chunks(np.random.default_rng(1), 300, 6, 2), vocab_size=300)
    assert (tok.settings.code_start, tok.settings.first_code_point) == ("letters", 0x100)
    out = tok.save(tmp_path / "tok")
    written = json.loads((out / "processor_config.json").read_text())
    assert list(written)[:7] == ["scale", "vocab_size", "min_token", "max_token", "min_coefficient",
                                 "time_horizon", "action_dim"]
    assert dict(tok.config) == written  # save makes the written config the tokenizer's
    back = FastTokenizer.load(out)
    assert back.settings == tok.settings and back.encode(np.zeros((1, 6, 2))) == tok.encode(np.zeros((1, 6, 2)))


def test_one_byte_view_serves_constraints_inspect_and_info(fast_plus):
    cv = fast_plus.capacity_per_id()
    np.testing.assert_array_equal(capacity_per_id(fast_plus), cv)
    cv[:] = 0  # a copy: the tokenizer's own stays intact
    assert fast_plus.capacity_per_id().max() > 0
    raw = fast_plus.id_bytes()
    for i in (0, 65, 300, 2047):
        row = fast_plus.describe_id(i)
        assert row["C_v"] == int(fast_plus.capacity_per_id()[i]) == sum(r != "cont" for r in row["byte_roles"])
        assert bytes.fromhex(row["bytes_hex"]) == raw[i] and row["dead"] is False
    assert fast_plus.describe_id(300)["byte_roles"] == ["lead2", "cont"]
    with pytest.raises(InputError, match=r"token id 2048 is outside the vocab \[0, 2048\)"):
        fast_plus.describe_id(2048)


def test_byte_roles_and_their_groups():
    roles = byte_roles(b"\x80A\xc5\x9a\xe4\xb8\xc5\xff")
    assert roles == ["cont", "ascii", "lead2", "cont", "lead3", "cont", "lead2", "invalid"]
    assert char_groups(roles) == ["cont", "ascii", "2-byte char", "lead of a 3-byte char",
                                  "lead of a 2-byte char", "invalid"]
