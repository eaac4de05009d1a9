"""Training the tiny policy: data pipeline, overfitting, resume equivalence, the bundle, fine-tuning, 2 devices."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("jax")

from fasttok.errors import ArtifactError  # noqa: E402
from fasttok.policy.config import train_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def write_demo_npz(path: Path, n_episodes: int = 3, T: int = 20, tasks=("push the block", "reach")) -> Path:
    """Smooth 2-D actions, 3-D states that identify the step, one task per episode (cycled)."""
    rng = np.random.default_rng(0)
    acts, states = [], []
    for e in range(n_episodes):
        t = np.arange(T)[:, None]
        acts.append(np.concatenate([np.sin(0.2 * t + e), np.cos(0.15 * t - e)], axis=1) + rng.normal(0, 0.01, (T, 2)))
        states.append(np.concatenate([t / T, np.full((T, 1), e / n_episodes), np.sin(0.2 * t + e)], axis=1))
    ends = np.cumsum([T] * n_episodes)
    np.savez(path, actions=np.concatenate(acts), states=np.concatenate(states), episode_ends=ends,
             tasks=np.array([tasks[e % len(tasks)] for e in range(n_episodes)]), fps=np.float64(20.0))
    return path


def tiny(data: Path, out: Path, **kw):
    base = dict(data=str(data), out=str(out), horizon="4steps", steps=30, batch_size=8, checkpoint_every=10,
                noise_mode="none", length_buckets=1)  # one compiled shape keeps the tests fast
    base.update(kw)
    return train_config("tiny", **base)


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> Path:
    return write_demo_npz(tmp_path_factory.mktemp("demo") / "demo.npz")


@pytest.fixture(scope="module")
def trained(demo, tmp_path_factory):
    from fasttok.policy.train import main

    out = tmp_path_factory.mktemp("runs") / "run"
    few = write_demo_npz(tmp_path_factory.mktemp("few") / "few.npz", n_episodes=2, T=10)  # 6 windows
    return main(tiny(few, out, steps=100, checkpoint_every=50, noise_mode="none")), out


def test_tiny_model_overfits_a_handful_of_chunks(trained):
    result, out = trained
    assert result.n_windows == 6
    losses = [m["loss"] for m in result.metrics]
    assert losses[0] > 4.0
    assert losses[-1] < 0.3, losses[-5:]  # measured ≈ 0.1 after 100 steps
    lines = [json.loads(s) for s in (out / "metrics.jsonl").read_text().splitlines()]
    steps = [m["step"] for m in lines]
    assert steps[-1] == 100 and all(b - a <= 5 for a, b in zip([0] + steps, steps))
    assert (out / "loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bundle_loads_with_everything(trained, fast_plus):
    import jax
    import jax.numpy as jnp

    from fasttok.policy import model as model_lib
    from fasttok.policy.checkpoints import CheckpointStore, load_bundle
    from fasttok.policy.prompt import training_batch

    result, out = trained
    b = load_bundle(out)
    assert b.template == "realfast" and b.horizon_steps == 4 and b.window_steps == 8 and b.action_dim == 2
    assert b.state_dim == 3 and b.fps == 20.0 and b.tokenizer.sha256 == fast_plus.sha256
    assert b.tables.horizon_steps == 4 and b.tables.action_dim == 2 and b.tables.B == result.B
    assert set(b.vocab.words) == {"push", "the", "block", "reach"}
    assert b.state_stats is not None and b.state_stats.dim == 3
    # params/ are the EMA of the final checkpoint
    store = CheckpointStore(out)
    meta = store.read_meta()
    assert meta["tokenizer_sha256"] == fast_plus.sha256 and store.latest_step() == 100
    store.close()
    seqs = training_batch(b.vocab, b.spec, ["reach"], np.zeros((1, 3)), [[[1, 2], [3]]])
    args = (jnp.asarray(seqs.tokens), jnp.asarray(seqs.ar_mask), jnp.asarray(seqs.valid), jnp.zeros((1, 3)))
    logits = model_lib.forward(jax.tree_util.tree_map(jnp.asarray, b.params), b.model_config, *args)
    again = model_lib.forward(jax.tree_util.tree_map(jnp.asarray, load_bundle(out).params), b.model_config, *args)
    assert np.array_equal(np.asarray(logits), np.asarray(again))


def test_bundle_refuses_another_tokenizer(trained):
    _, out = trained
    from fasttok.policy.checkpoints import load_bundle

    with pytest.raises(ArtifactError, match="tokenizer"):
        load_bundle(out, tokenizer_sha256="0" * 64)


def test_resume_equals_an_uninterrupted_run(demo, tmp_path):
    from fasttok.policy.checkpoints import load_params
    from fasttok.policy.train import main

    cfg_a = tiny(demo, tmp_path / "a", steps=10, checkpoint_every=5, noise_mode="dct")
    main(cfg_a)

    def stop_at_5(p):
        if p.step == 5:
            raise KeyboardInterrupt

    cfg_b = replace(cfg_a, out=str(tmp_path / "b"))
    with pytest.raises(KeyboardInterrupt):
        main(cfg_b, on_progress=stop_at_5)
    assert not (tmp_path / "b" / "policy.json").exists()
    res = main(replace(cfg_b, resume=True))
    assert res.resumed_from == 5
    a, b = load_params(tmp_path / "a" / "params"), load_params(tmp_path / "b" / "params")
    import jax

    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-6)
    with pytest.raises(ArtifactError, match="steps"):
        main(replace(cfg_b, resume=True, steps=12))


def test_resume_reads_an_option_a_checkpoint_predates_as_its_default(demo, tmp_path):
    from fasttok.policy.train import _check_resume_config

    cfg = tiny(demo, tmp_path / "r", steps=10)
    older = {k: v for k, v in cfg.to_dict().items() if k != "state_features"}  # written before the option existed
    _check_resume_config(older, cfg)
    with pytest.raises(ArtifactError, match="state_features = 'raw', now 'auto'"):
        _check_resume_config({**older, "state_features": "raw"}, cfg)


def test_perturbed_prefix_has_no_loss_on_its_action_tokens(demo, fast_plus):
    from fasttok.policy.data import PrefixNoise, build_training_data
    from fasttok.readers import open_source

    data = build_training_data(open_source(demo), fast_plus, "realfast", 4, noise=PrefixNoise(prob=1.0, std=0.3))
    batch = data.sample(0, 16, seed=1)
    v = data.vocab
    assert batch.n_perturbed > 0
    clean = data.batch(np.arange(3))
    for seqs, off in ((batch.seqs, True), (clean.seqs, False)):
        tok, loss = seqs.tokens, seqs.loss_mask
        for i in range(len(tok)):
            a = int(np.flatnonzero(tok[i] == v.action_id)[0])
            n = int(np.flatnonzero(tok[i] == v.next_action_id)[0])
            assert loss[i, a]  # the Action: header keeps its loss
            if off and i < batch.n_perturbed:
                continue
            if not off:
                assert loss[i, a + 1 : n].all()
            assert loss[i, n:][seqs.valid[i, n:]].all()  # Next Action: chunk EOS always
    # perturbation changes prefix tokens but never the target chunk
    rng = np.random.default_rng(0)
    noisy = data.batch(np.arange(4), rng)
    ref = data.batch(np.arange(4))
    for i in range(4):
        n_ref = ref.seqs.tokens[i][ref.seqs.valid[i]].tolist()
        n_noisy = noisy.seqs.tokens[i][noisy.seqs.valid[i]].tolist()
        cut_r, cut_n = n_ref.index(v.next_action_id), n_noisy.index(v.next_action_id)
        assert n_ref[cut_r:] == n_noisy[cut_n:]


def test_fast_base_finetuned_into_realfast_grows_the_vocabulary(demo, tmp_path):
    from fasttok.policy.checkpoints import load_bundle, load_params
    from fasttok.policy.train import main, prepare

    base = tmp_path / "base"
    main(tiny(demo, base, template="fast", steps=5))
    new = write_demo_npz(tmp_path / "new.npz", tasks=("open the drawer", "reach"))
    cfg = tiny(new, tmp_path / "ft", steps=5, init=str(base))
    prep = prepare(cfg)  # the initial weights: old rows carried over to their new ids
    old_b = load_bundle(base)
    old = load_params(base / "params")
    v, ov = prep.data.vocab, old_b.vocab
    embed = np.asarray(prep.params["embed"])
    for w in ("push", "reach"):
        np.testing.assert_array_equal(embed[v.index[w]], old["embed"][ov.index[w]])
    np.testing.assert_array_equal(embed[v.action_base : v.size], old["embed"][ov.action_base : ov.size])
    np.testing.assert_array_equal(np.asarray(prep.params["layers"]["w1"]), old["layers"]["w1"])
    res = main(cfg)
    b = load_bundle(tmp_path / "ft")
    assert sorted(res.facts["new_words"]) == ["drawer", "open"] and b.template == "realfast"
    assert {"push", "drawer"} <= set(b.vocab.words)
    assert b.policy["init"] == str(base) and b.train_config.learning_rate == b.train_config.finetune_lr


_MESH_SCRIPT = r"""
import json, sys
import numpy as np
import jax
from fasttok.policy.config import train_config
from fasttok.policy.train import prepare, make_train_step, data_mesh, shard_batch, batch_arrays, init_state
from fasttok.policy.optimizer import make_optimizer
cfg = train_config("tiny", data=sys.argv[1], out="unused", horizon="4steps", batch_size=8, steps=4, length_buckets=1)
prep = prepare(cfg)
mesh = data_mesh()
opt = make_optimizer(cfg.learning_rate, 4)
state = init_state(prep.params, opt, mesh)
step = make_train_step(prep.model_config, opt, cfg.ema)
losses = []
for i in range(4):
    batch = shard_batch(batch_arrays(prep.data.sample(i, 8, 0)), mesh)
    state, m = step(state, batch)
    losses.append(float(m["loss"]))
print(json.dumps({"devices": len(jax.devices()), "losses": losses}))
"""


def test_two_device_mesh_gives_the_loss_of_one(demo):
    def run(n):
        env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={n}", "JAX_PLATFORMS": "cpu",
               "PYTHONPATH": f"{ROOT}{os.pathsep}{ROOT / 'cli'}"}
        got = subprocess.run([sys.executable, "-c", _MESH_SCRIPT, str(demo)], env=env, capture_output=True, text=True,
                             timeout=300)
        assert got.returncode == 0, got.stderr[-2000:]
        return json.loads(got.stdout.strip().splitlines()[-1])

    one, two = run(1), run(2)
    assert one["devices"] == 1 and two["devices"] == 2
    # same global batch, same updates: equal up to float32 summation order
    np.testing.assert_allclose(two["losses"], one["losses"], rtol=1e-5)


def test_sampling_is_deterministic_and_buckets_cover_every_window(fast_plus):
    from conftest import LEROBOT_V3

    from fasttok.policy.data import build_training_data
    from fasttok.readers import open_source

    data = build_training_data(open_source(LEROBOT_V3), fast_plus, "realfast", 8)
    groups = data.buckets()
    lengths = data.seq_lengths()
    assert len(groups) >= 2 and lengths.max() + 4 <= groups[-1][0] <= data.spec.max_len(data.vocab)
    # the prompt layout leaves the deployment prefix headroom over the longest training chunk
    assert data.spec.max_chunk_tokens > data.report["max_chunk_tokens_train"]
    assert sorted(np.concatenate([m for _, m in groups]).tolist()) == list(range(data.n_windows))
    for L, members in groups:
        assert lengths[members].max() <= L
    a, b = data.sample(7, 32, seed=3), data.sample(7, 32, seed=3)
    assert np.array_equal(a.seqs.tokens, b.seqs.tokens) and np.array_equal(a.seqs.loss_mask, b.seqs.loss_mask)
    assert a.seqs.tokens.shape[1] in {L for L, _ in groups}
    assert not np.array_equal(a.seqs.tokens, data.sample(8, 32, seed=3).seqs.tokens)


def test_state_formats_and_state_free_policies_prepare(demo, tmp_path):
    from fasttok.policy.train import prepare

    bins = prepare(tiny(demo, tmp_path / "x", state_format="bins"))
    v = bins.data.vocab
    assert v.n_state_slots == 0 and bins.model_config.state_dim == 0 and not bins.model_config.uses_state_projection
    row = bins.data.batch([0]).seqs.tokens[0]
    assert ((row >= v.state_bin_base) & (row < v.state_slot_base)).sum() == 3  # one bin token per state dim
    slots = prepare(tiny(demo, tmp_path / "x", bf16=True))
    assert slots.model_config.uses_state_projection and slots.model_config.dtype == "bfloat16"
    bare = tmp_path / "bare.npz"
    np.savez(bare, actions=np.random.rand(40, 2), episode_ends=np.array([20, 40]))
    free = prepare(tiny(bare, tmp_path / "y", allow_no_state=True, allow_no_task=True))
    assert free.data.states is None and free.model_config.state_dim == 0 and free.data.vocab.words == ()
    assert free.data.sample(0, 4).states is None


def test_loss_from_the_first_target_equals_the_full_loss(demo, fast_plus):
    """Training computes logits only from TrainingData.first_target on: same loss and gradients, no target lost."""
    import jax
    import jax.numpy as jnp

    from fasttok.policy.data import PrefixNoise, build_training_data
    from fasttok.policy.train import batch_arrays, loss_fn, prepare
    from fasttok.readers import open_source

    # instructions of different lengths: the shortest prefix sets the start
    data = build_training_data(open_source(demo), fast_plus, "realfast", 4, noise=PrefixNoise(prob=0.5, std=0.3))
    start = data.first_target()
    v = data.vocab
    arrays = batch_arrays(data.sample(0, 16, seed=2))
    first_header = (arrays["tokens"] == v.action_id).argmax(axis=1)  # position of Action:, the first target
    assert first_header.min() == start + 1 and first_header.max() > start + 1
    assert not arrays["loss_mask"][:, : start + 1].any()
    prep = prepare(replace(tiny(demo, "unused"), template="realfast"))
    batch = {k: jnp.asarray(x) for k, x in batch_arrays(prep.data.sample(0, 16, seed=2)).items()}
    s = prep.data.first_target()
    assert s > 0
    (full, aux_f), g_full = jax.value_and_grad(loss_fn, has_aux=True)(prep.params, prep.model_config, batch)
    (cut, aux_c), g_cut = jax.value_and_grad(loss_fn, has_aux=True)(prep.params, prep.model_config, batch, s)
    assert float(aux_f["n_targets"]) == float(aux_c["n_targets"]) > 0
    np.testing.assert_allclose(float(cut), float(full), rtol=1e-5)
    for a, b in zip(jax.tree_util.tree_leaves(g_full), jax.tree_util.tree_leaves(g_cut)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6)


def test_state_noise_perturbs_varying_state_dims_only_and_is_deterministic(fast_plus, tmp_path):
    from fasttok.policy.data import build_training_data
    from fasttok.readers import open_source

    demo = write_demo_npz(tmp_path / "d.npz", n_episodes=1)  # one episode: state dim 1 (the episode index) is constant
    data = build_training_data(open_source(demo), fast_plus, "realfast", 4)
    clean = data.sample(3, 64, seed=1).states
    data.state_noise = 0.05
    a, b = data.sample(3, 64, seed=1), data.sample(3, 64, seed=1)
    assert np.array_equal(a.states, b.states) and a.states.dtype == np.float32
    diff = a.states - clean
    assert np.all(diff[:, 1] == 0)  # a constant dimension stays exact
    assert 0.03 < diff[:, [0, 2]].std() < 0.07  # σ in normalized units on the varying ones
    assert np.array_equal(data.batch(np.arange(4)).states, data.states[:4])  # no rng: clean


def test_small_preset_pins_the_measured_recipe():
    """The defaults behind the README's quality figures (issue 9): changing one means re-measuring them."""
    cfg = train_config("small", data="d", out="o")
    assert (cfg.model, cfg.total_steps, cfg.batch_size, cfg.learning_rate) == ("small", 2000, 32, 3e-3)
    assert (cfg.warmup_frac, cfg.ema, cfg.clip_norm, cfg.weight_decay) == (0.1, 0.999, 1.0, 0.01)
    assert (cfg.noise_mode, cfg.noise_prob, cfg.noise_std, cfg.noise_freqs, cfg.state_noise) == ("dct", 0.5, 0.1, 2, 0.0)
    assert (cfg.state_format, cfg.n_state_slots, cfg.length_buckets) == ("slots", 2, 3)
    assert cfg.total_steps * cfg.batch_size == 64_000  # the training examples that fit the 10 CPU-minute budget


def test_a_checkpoint_written_before_the_word_rule_was_recorded_still_resumes(demo, tmp_path):
    """Its vocabulary JSON (format 1, no word_rule) means the ascii split: --resume rebuilds the vocabulary
    with that split and accepts it (a plain comparison of the two JSON objects refused every such resume)."""
    from fasttok.policy.train import main

    cfg = tiny(demo, tmp_path / "run", steps=10, checkpoint_every=5)
    main(cfg)
    for meta_file in (tmp_path / "run" / "checkpoints").glob("*/meta/metadata"):
        meta = json.loads(meta_file.read_text())
        meta["vocab"] = {k: v for k, v in meta["vocab"].items() if k != "word_rule"} | {"format": 1}
        meta_file.write_text(json.dumps(meta))
    out = main(replace(cfg, resume=True))
    assert out.resumed_from == 10
    vocab = json.loads((tmp_path / "run" / "vocab.json").read_text())
    assert (vocab["format"], vocab["word_rule"]) == (2, "ascii")  # the resumed run keeps its split
