"""``fasttok finetune``: a tiny run end to end, and bad inputs that exit 2 with one line."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("jax")

from conftest import LEROBOT_V3  # noqa: E402
from test_policy_train import write_demo_npz  # noqa: E402

from fasttok_cli.app import main  # noqa: E402

TINY = ["--config", "tiny", "--horizon", "4steps", "--batch-size", "8"]


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> Path:
    return write_demo_npz(tmp_path_factory.mktemp("cli") / "demo.npz")


@pytest.fixture(scope="module")
def cli_run(demo, tmp_path_factory):
    out = tmp_path_factory.mktemp("cli_runs") / "run"
    rc = main(["finetune", str(demo), "-o", str(out), *TINY, "--steps", "12", "--json"])
    assert rc == 0
    return out


@pytest.fixture(scope="module")
def other_tokenizer(tmp_path_factory) -> Path:
    """FAST+ with a reformatted tokenizer.json: the same BPE, another sha256."""
    from fasttok.tokenizer import bundled_path

    d = tmp_path_factory.mktemp("tok") / "other"
    shutil.copytree(bundled_path(), d)
    tj = d / "tokenizer.json"
    tj.write_text(json.dumps(json.loads(tj.read_text()), indent=1))
    return d


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    lines = [line for line in err if line.startswith("fasttok: error:")]
    assert len(lines) == 1, err
    return lines[0]


def test_finetune_writes_a_complete_bundle(cli_run, capsys):
    names = {p.name for p in cli_run.iterdir()}
    assert {"policy.json", "vocab.json", "tokenizer", "norm_stats.json", "params", "constraints", "metrics.jsonl",
            "loss.png", "checkpoints"} <= names
    policy = json.loads((cli_run / "policy.json").read_text())
    assert policy["template"] == "realfast" and policy["horizon_steps"] == 4 and policy["window_steps"] == 8
    assert policy["action_dim"] == 2 and policy["state_dim"] == 3 and policy["fps"] == 20.0
    assert policy["tables"]["B"] >= 1 and "99%" in policy["tables"]["source"]
    # the preset's scene shift is configured, but raw states declare no positions: nothing was shifted
    assert policy["train"]["state_shift"] == 0.03 and policy["state_shift_m"] == 0.0
    metrics = [json.loads(s) for s in (cli_run / "metrics.jsonl").read_text().splitlines()]
    assert [m["step"] for m in metrics] == [5, 10, 12]
    norm = json.loads((cli_run / "norm_stats.json").read_text())
    assert len(norm["actions"]["q01"]) == 2 and len(norm["states"]["q99"]) == 3


def test_source_without_states_or_tasks_is_refused(tmp_path, capsys):
    p = tmp_path / "bare.npz"
    np.savez(p, actions=np.random.rand(40, 2), episode_ends=np.array([20, 40]), tasks=np.array(["a", "b"]))
    assert main(["finetune", str(p), "-o", str(tmp_path / "r"), *TINY]) == 2
    line = _one_line_error(capsys)
    assert "no per-step states" in line and "--no-state" in line
    np.savez(p, actions=np.random.rand(40, 2), states=np.random.rand(40, 3), episode_ends=np.array([20, 40]))
    assert main(["finetune", str(p), "-o", str(tmp_path / "r"), *TINY]) == 2
    line = _one_line_error(capsys)
    assert "no task instructions" in line and "--no-task" in line
    np.savez(p, actions=np.random.rand(40, 2), states=np.full((40, 3), np.nan), episode_ends=np.array([20, 40]),
             tasks=np.array(["a", "b"]))
    assert main(["finetune", str(p), "-o", str(tmp_path / "r"), *TINY]) == 2
    assert "the states: no finite states" in _one_line_error(capsys)  # was worded as if the actions were NaN
    assert not (tmp_path / "r").exists()


def test_tables_for_another_m_or_d_are_refused(demo, tmp_path, capsys, fast_plus):
    from fasttok.constraints import build_tables

    for m, d in ((5, 2), (4, 3)):
        tdir = tmp_path / f"t{m}{d}"
        build_tables(fast_plus, B=40, horizon_steps=m, action_dim=d).save(tdir)
        assert main(["finetune", str(demo), "-o", str(tmp_path / "r"), *TINY, "--tables", str(tdir)]) == 2
        line = _one_line_error(capsys)
        assert f"m = {m} steps and d = {d}" in line and "m = 4 and d = 2" in line


def test_tables_too_small_for_the_training_chunks_are_trained_with_a_warning(demo, tmp_path, capsys, fast_plus):
    from fasttok.constraints import build_tables

    build_tables(fast_plus, B=4, horizon_steps=4, action_dim=2).save(tmp_path / "small")
    out = tmp_path / "r"
    assert main(["finetune", str(demo), "-o", str(out), *TINY, "--steps", "4", "--tables", str(tmp_path / "small")]) == 0
    warned = [x for x in capsys.readouterr().err.splitlines() if x.startswith("warning: --tables B = 4 fits")]
    assert len(warned) == 1 and "of the training chunks" in warned[0]
    share = json.loads((out / "policy.json").read_text())["tables_share_within_B"]
    assert 0.0 <= share < 0.95 and f"{share:.1%}" in warned[0]


def test_another_tokenizer_is_refused_by_resume_and_init(cli_run, demo, other_tokenizer, tmp_path, capsys):
    assert main(["finetune", str(demo), "-o", str(cli_run), *TINY, "--steps", "12", "--resume",
                 "--tokenizer", str(other_tokenizer)]) == 2
    assert "tokenizer" in _one_line_error(capsys)
    assert main(["finetune", str(demo), "-o", str(tmp_path / "ft"), *TINY, "--init", str(cli_run),
                 "--tokenizer", str(other_tokenizer)]) == 2
    assert "tokenizer sha256" in _one_line_error(capsys)
    assert (cli_run / "policy.json").is_file()  # a refused resume leaves the run as it was
    wide = tmp_path / "wide.npz"
    d = np.load(demo)
    np.savez(wide, **{**d, "states": np.concatenate([d["states"], d["states"]], axis=1)})
    assert main(["finetune", str(wide), "-o", str(tmp_path / "ft2"), *TINY, "--init", str(cli_run)]) == 2
    assert "the --init run's states have 3 dimension(s), this source's 6" in _one_line_error(capsys)


def test_bad_options_exit_2(demo, tmp_path, capsys):
    assert main(["finetune", str(demo), "-o", str(tmp_path / "r"), *TINY, "--template", "slow"]) == 2
    assert "template" in _one_line_error(capsys)
    assert main(["finetune", str(demo), "-o", str(tmp_path / "r"), *TINY, "--prefix-noise", "loud"]) == 2
    assert "prefix noise" in _one_line_error(capsys)
    assert main(["finetune", str(demo), "-o", str(tmp_path / "r"), *TINY, "--state-features", "polar"]) == 2
    assert "unknown state features 'polar'" in _one_line_error(capsys)
    assert main(["finetune", str(demo), "-o", str(tmp_path / "r"), *TINY, "--state-features", "metaworld-relative"]) == 2
    assert "needs 39-dimensional states; the source has 3" in _one_line_error(capsys)
    assert main(["finetune", str(demo), "-o", str(tmp_path / "r"), *TINY, "--state-shift", "0.5"]) == 2
    assert "state shift must be in [0, 0.2] metres, got 0.5" in _one_line_error(capsys)
    assert main(["finetune", str(demo), "-o", str(tmp_path / "r"), *TINY, "--resume"]) == 2
    assert "holds no checkpoints" in _one_line_error(capsys)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    assert main(["finetune", str(demo), "-o", str(foreign), *TINY]) == 2
    assert "refusing to replace" in _one_line_error(capsys)


def test_lerobot_fixture_prepares_states_tasks_and_the_model():
    from fasttok.policy.config import train_config
    from fasttok.policy.train import prepare

    prep = prepare(train_config("tiny", data=str(LEROBOT_V3), out="unused"))
    d = prep.data
    assert d.action_dim == 4 and d.state_dim == 39 and prep.horizon_steps == 8 and d.fps == 80.0
    assert {"pick", "place", "push", "reach"} <= set(d.vocab.words)
    assert d.windows.shape[1] == 16 and d.states.shape == (d.n_windows, 39)
    assert prep.model_config.vocab_size == d.vocab.size and prep.model_config.state_dim == 39
    assert prep.model_config.max_len >= d.spec.max_len(d.vocab)
    assert sum(len(m) for _, m in d.buckets()) == d.n_windows
    assert d.state_features == "raw"  # LeRobot wrote this dataset without state names: auto keeps the raw state


def test_relative_state_features_on_request_extend_the_states_before_their_statistics():
    from fasttok.policy.config import train_config
    from fasttok.policy.train import prepare
    from fasttok.readers import open_source
    from fasttok.state_features import METAWORLD_RELATIVE

    prep = prepare(train_config("tiny", data=str(LEROBOT_V3), out="unused", state_features="metaworld-relative"))
    d = prep.data
    assert d.state_features == "metaworld-relative" and d.states.shape == (d.n_windows, 54)
    assert prep.model_config.state_dim == 54 and d.spec.state_dim == 54 and d.report["state_features"] == d.state_features
    raw = np.concatenate([r.states for r in open_source(LEROBOT_V3).iter_records()])
    offsets = METAWORLD_RELATIVE.apply(raw)[:, 39:]
    assert np.allclose(d.state_stats.q01[39:], np.quantile(offsets, 0.01, axis=0), atol=1e-6)
    assert np.allclose(d.state_stats.q99[39:], np.quantile(offsets, 0.99, axis=0), atol=1e-6)
    assert d.state_stats.names[39] == "obj0_minus_hand_x" and len(d.state_stats.names) == 54


def test_noise_options_default_to_the_preset(demo, tmp_path, monkeypatch):
    from dataclasses import replace

    from fasttok.policy import config

    preset = replace(config.TRAIN_CONFIGS["tiny"], noise_std=0.27, noise_prob=0.4, state_noise=0.02)
    monkeypatch.setitem(config.TRAIN_CONFIGS, "tiny", preset)
    out = tmp_path / "run"
    assert main(["finetune", str(demo), "-o", str(out), *TINY, "--steps", "2", "--json"]) == 0
    train = json.loads((out / "policy.json").read_text())["train"]
    assert (train["noise_std"], train["noise_prob"], train["state_noise"]) == (0.27, 0.4, 0.02)
    out2 = tmp_path / "run2"
    assert main(["finetune", str(demo), "-o", str(out2), *TINY, "--steps", "2", "--noise-std", "0.2",
                 "--state-noise", "0", "--json"]) == 0
    train = json.loads((out2 / "policy.json").read_text())["train"]
    assert (train["noise_std"], train["noise_prob"], train["state_noise"]) == (0.2, 0.4, 0.0)


@pytest.fixture()
def demo_dir(tmp_path) -> Path:
    """demos/: two demo .npz files (other instructions) and, sorted between them, one without states."""
    root = tmp_path / "demos"
    root.mkdir()
    write_demo_npz(root / "a.npz")
    np.savez(root / "b.npz", actions=np.random.default_rng(1).random((40, 2)), episode_ends=np.array([20, 40]),
             tasks=np.array(["a", "b"]), fps=np.float64(20.0))
    write_demo_npz(root / "c.npz", n_episodes=2, tasks=("open the door",))
    return root


def test_a_directory_trains_as_one_source_and_a_file_without_states_is_named(demo_dir, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["finetune", str(demo_dir), "-o", str(out), *TINY, "--steps", "2"]) == 2
    err = capsys.readouterr().err
    assert sum(1 for line in err.splitlines() if "b.npz has no per-step states, the others have 3" in line) == 1
    assert "fasttok: error: 1 of 3 file(s)" in err and "--skip-bad" in err and not out.exists()
    assert main(["finetune", str(demo_dir), "-o", str(out), *TINY, "--steps", "2", "--skip-bad", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    policy = json.loads((out / "policy.json").read_text())
    assert policy["n_episodes"] == 5 and policy["source"] == str(demo_dir)  # 3 + 2 episodes, b.npz skipped
    assert summary["n_windows"] == 5 * (20 - 8 + 1) and policy["state_dim"] == 3
    words = set(json.loads((out / "vocab.json").read_text())["words"])
    assert {"push", "reach", "open", "door"} <= words  # instructions of both used files


def test_skip_bad_on_one_file_is_refused(demo, tmp_path, capsys):
    assert main(["finetune", str(demo), "-o", str(tmp_path / "r"), *TINY, "--skip-bad"]) == 2
    assert "--skip-bad applies to a directory or glob" in _one_line_error(capsys)


def test_a_directory_of_lerobot_datasets_prepares_as_one_source(tmp_path):
    from fasttok.policy.config import train_config
    from fasttok.policy.train import prepare
    from fasttok_cli.source_options import check_data_sources, open_data
    from fasttok_cli.source_params import SourceOptions

    root = tmp_path / "datasets"
    for name in ("one", "two"):
        shutil.copytree(LEROBOT_V3, root / name)
    opts = SourceOptions()
    opened = open_data(root, opts, listed=check_data_sources([root], opts), needs=frozenset({"states", "tasks"}))
    single = prepare(train_config("tiny", data=str(LEROBOT_V3), out="unused")).data
    both = prepare(train_config("tiny", data=str(root), out="unused"), opened.episodes).data
    assert opened.many and both.n_episodes == 2 * single.n_episodes and both.n_windows == 2 * single.n_windows
    assert both.state_dim == 39 and set(both.task_texts) == set(single.task_texts)


def test_ctrl_c_during_the_first_compile_exits_130_with_a_checkpoint_to_resume(demo, tmp_path):
    """The console script, interrupted while XLA compiles the first step (its teardown crashed, exit 139, in 3 of
    4 such interrupts before the exit skipped it): exit 130, one interrupted line, a resumable checkpoint."""
    import os
    import signal
    import subprocess
    import sys
    import time

    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "NO_COLOR": "1", "PYTHONPATH": os.pathsep.join([str(root), str(root / "cli")])}
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "fasttok_cli.app", "finetune", str(demo), "-o", str(out), *TINY,
                             "--steps", "5000"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 120
        while not (out / "checkpoints").is_dir():  # the store exists: the first step is being compiled
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.stderr else ""
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        err = proc.communicate(timeout=120)[1]
        assert proc.returncode == 130, err
    finally:
        if proc.poll() is None:
            proc.kill()
    assert err.strip().splitlines()[-1] == "fasttok: interrupted" and "Segmentation" not in err
    assert "step 5/" not in err  # it was interrupted inside the first compile
    assert any(p.name.isdigit() for p in (out / "checkpoints").iterdir())
    assert "checkpointed in" in err and "rerun the same command with --resume" in err
