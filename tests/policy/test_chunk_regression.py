"""The auxiliary chunk regression: headers and targets in the batch, the head's shape, the loss, that it learns."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("jax")

from test_policy_train import tiny, write_demo_npz  # noqa: E402

from fasttok.errors import InputError  # noqa: E402
from fasttok.policy.config import train_config  # noqa: E402


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    return write_demo_npz(tmp_path_factory.mktemp("demo") / "demo.npz", n_episodes=4, T=24)


@pytest.mark.parametrize("template, parts", [("realfast", 2), ("fast", 1)])
def test_batches_carry_each_header_position_and_the_clean_chunk_after_it(demo, template, parts):
    from fasttok.policy.train import batch_arrays, prepare

    prep = prepare(replace(tiny(demo, "unused"), template=template, noise_mode="dct", noise_prob=1.0, noise_std=0.3))
    data, cfg, v = prep.data, prep.model_config, prep.data.vocab
    m, d = prep.horizon_steps, data.action_dim
    assert data.chunk_regression and data.chunk_width == m * d == cfg.chunk_head
    assert prep.params["chunk_w"].shape == (cfg.d_model, m * d) and prep.params["chunk_b"].shape == (m * d,)
    idx = np.array([0, 5, 17, 30])
    b = data.batch(idx, np.random.default_rng(0))
    if template == "realfast":
        assert b.n_perturbed == len(idx)  # noisy prefixes: the targets stay the clean chunks
    assert b.chunk_headers.shape == (4, parts) and b.chunk_targets.shape == (4, parts, m * d)
    rows = np.arange(4)[:, None]
    want = [v.action_id, v.next_action_id][:parts]
    assert (b.seqs.tokens[rows, b.chunk_headers] == np.array(want)).all()
    for j, i in enumerate(idx):
        np.testing.assert_array_equal(b.chunk_targets[j].reshape(parts * m, d), data.windows[i].astype(np.float32))
    arrays = batch_arrays(b)
    assert arrays["chunk_headers"] is b.chunk_headers and arrays["chunk_targets"] is b.chunk_targets


def test_the_loss_adds_the_weighted_mse_and_the_token_loss_is_unchanged(demo):
    import jax.numpy as jnp

    from fasttok.policy.train import batch_arrays, loss_fn, prepare

    prep = prepare(tiny(demo, "unused"))
    batch = {k: jnp.asarray(x) for k, x in batch_arrays(prep.data.sample(0, 8, seed=1)).items()}
    plain, aux0 = loss_fn(prep.params, prep.model_config, batch)  # weight 0: the token loss alone
    total, aux = loss_fn(prep.params, prep.model_config, batch, 0, 2.5)
    assert "chunk_mse" not in aux0 and float(aux["chunk_mse"]) > 0
    np.testing.assert_allclose(float(aux["token_loss"]), float(plain), rtol=1e-6)
    np.testing.assert_allclose(float(total), float(plain) + 2.5 * float(aux["chunk_mse"]), rtol=1e-5)


def test_training_fits_the_chunks_and_off_means_no_head(demo, tmp_path):
    from fasttok.policy.checkpoints import load_bundle
    from fasttok.policy.train import main

    on = main(tiny(demo, tmp_path / "on", steps=60, chunk_loss=1.0))
    mse = [r["chunk_mse"] for r in on.metrics]
    assert len(mse) == len(on.metrics) and mse[-1] < 0.5 * mse[0]  # the head learns the chunks
    assert "chunk_w" in load_bundle(tmp_path / "on").params  # saved with the run; decoding never reads it
    off = main(tiny(demo, tmp_path / "off", steps=5, chunk_loss=0.0))
    assert all("chunk_mse" not in r for r in off.metrics)
    assert "chunk_w" not in load_bundle(tmp_path / "off").params
    assert json.loads((tmp_path / "off" / "policy.json").read_text())["model"]["chunk_head"] == 0


def test_a_bad_weight_is_one_line(tmp_path):
    with pytest.raises(InputError, match="chunk loss weight"):
        train_config("tiny", data="x", out=str(tmp_path), chunk_loss=-1.0)
