"""Executed prefixes: a DART recording's executed actions as the training prefix, the target its labels."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("jax")

from fasttok.errors import InputError  # noqa: E402
from fasttok.policy.config import train_config  # noqa: E402
from fasttok.policy.data import EXECUTED_KEY, PrefixNoise, build_training_data  # noqa: E402
from fasttok.readers import ReadOptions, open_source  # noqa: E402
from fasttok.writers.lerobot import FrameRecord, write_lerobot_records  # noqa: E402


def write_dart(path: Path, n: int = 3, T: int = 30, executed: bool = True) -> Path:
    """Smooth labels, executed = labels + a slow drift, 3-D states, two instructions."""
    rng = np.random.default_rng(0)
    recs = []
    for e in range(n):
        t = np.arange(T)[:, None]
        labels = np.concatenate([0.5 * np.sin(0.2 * t + e), 0.4 * np.cos(0.15 * t - e)], axis=1)
        drift = np.cumsum(rng.normal(0, 0.05, (T, 2)), axis=0)
        states = np.concatenate([t / T, np.full((T, 1), e / n), np.sin(0.2 * t + e)], axis=1)
        extra = {EXECUTED_KEY: np.clip(labels + drift, -1, 1)} if executed else None
        recs.append(FrameRecord(labels, states, ("push", "reach")[e % 2], extra))
    write_lerobot_records(lambda: recs, path, fps=20.0, action_names=["a0", "a1"], state_names=["s0", "s1", "s2"],
                          extra_names={EXECUTED_KEY: ["e0", "e1"]} if executed else None)
    return path


def test_auto_resolves_to_executed_only_when_the_source_has_them():
    assert PrefixNoise("auto").resolved(True).mode == "executed"
    assert PrefixNoise("auto").resolved(False).mode == "dct"
    assert PrefixNoise("dct").resolved(True).mode == "dct"
    with pytest.raises(InputError, match=EXECUTED_KEY):
        PrefixNoise("executed").resolved(False)
    with pytest.raises(InputError, match="prefix noise mode"):
        PrefixNoise("sometimes")


def test_executed_prefixes_replace_the_prefix_keep_the_target_and_mask_its_loss(fast_plus, tmp_path):
    src = write_dart(tmp_path / "dart")
    labels = list(open_source(src))
    executed = list(open_source(src, ReadOptions(keys=(EXECUTED_KEY,))))
    assert not np.allclose(labels[0], executed[0])
    data = build_training_data(open_source(src), fast_plus, "realfast", 4, noise=PrefixNoise("executed", prob=1.0),
                               executed=executed)
    assert data.executed_ids is not None and len(data.executed_ids) == data.n_windows
    # window 0 is episode 0's steps 0..7: its executed prefix is the tokenized executed steps 0..3
    norm, _ = data.action_stats.normalize(np.asarray(executed[0][:4], np.float64))
    assert data.executed_ids[0] == list(fast_plus.encode(norm[None])[0])
    assert data.executed_ids[0] != data.chunk_ids[0][0]
    v = data.vocab
    clean = data.batch(np.arange(6))
    noisy = data.batch(np.arange(6), np.random.default_rng(0))
    assert noisy.n_perturbed == sum(x is not None for x in data.executed_ids[:6]) > 0
    for i in range(6):
        t_c, t_n = clean.seqs.tokens[i], noisy.seqs.tokens[i]
        nxt_c, nxt_n = int(np.argmax(t_c == v.next_action_id)), int(np.argmax(t_n == v.next_action_id))
        end_c = int(np.argmax(t_c == v.eos_id))
        # the target chunk (Next Action: ... EOS) is the clean label chunk in both
        assert list(t_n[nxt_n: nxt_n + end_c - nxt_c + 1]) == list(t_c[nxt_c: end_c + 1])
        act = int(np.argmax(t_n == v.action_id))
        assert not noisy.seqs.loss_mask[i, act + 1: nxt_n].any()  # no loss on the executed prefix's tokens
        assert noisy.seqs.loss_mask[i, nxt_n: nxt_n + end_c - nxt_c + 1].sum() > 0


def test_finetune_reads_the_executed_feature_or_refuses_without_it(tmp_path):
    from fasttok.policy.train import prepare

    with_ex, without = write_dart(tmp_path / "with"), write_dart(tmp_path / "without", executed=False)
    cfg = train_config("tiny", data=str(with_ex), out=str(tmp_path / "o"), horizon="4steps", length_buckets=1,
                       noise_mode="auto")
    assert train_config("tiny").noise_mode == "dct"  # the default
    prep = prepare(cfg)
    assert prep.data.noise.mode == "executed" and prep.data.report["prefix_noise"] == "executed"
    assert prepare(replace(cfg, data=str(without))).data.noise.mode == "dct"
    with pytest.raises(InputError, match=EXECUTED_KEY):
        prepare(replace(cfg, data=str(without), noise_mode="executed"))
