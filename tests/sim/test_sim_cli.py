"""``fasttok eval`` / ``fasttok record`` end to end: JSON keys, results.json + plots, one-line errors (exit 2)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fasttok.sim.evaluate import EvalConfig, main as evaluate

ROOT = Path(__file__).resolve().parents[2]
ISSUE_KEYS = {"episodes", "success_rate", "success_ci90", "progress_rate", "mean_steps_to_success", "pauses",
              "initial_wait_steps", "inferences", "decode_failures", "latency_ms"}


def one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("fasttok: error: "), err
    return lines[0]


def test_eval_expert_json_has_the_issue_keys(run_cli):
    code, out, err = run_cli("eval", "expert", "--tasks", "reach,drawer-close", "--episodes", "2", "--protocol",
                             "realfast", "--horizon", "4steps", "--delay-steps", "2", "--max-steps", "200", "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["format"] == 1 and set(doc["per_task"]) == {"reach-v3", "drawer-close-v3"}
    for block in (doc["overall"], *doc["per_task"].values()):
        assert ISSUE_KEYS <= set(block)
        assert set(block["latency_ms"]) == {"mean", "p99", "max"}
    o = doc["overall"]
    assert o["episodes"] == 4 and o["success_rate"] == 1.0 and o["initial_wait_steps"] == 2.0 and o["pauses"] == 0
    assert o["success_ci90"][0] < 1.0 == o["success_ci90"][1]
    assert doc["horizon_steps"] == 4 and doc["delay"]["fixed_steps"] == 2 and doc["seeds"] == [1000, 1001]


def test_eval_out_dir_has_episode_rows_and_plots(run_cli, tmp_path):
    code, out, err = run_cli("eval", "expert", "--tasks", "reach", "--episodes", "2", "--protocol", "sync",
                             "--horizon", "4steps", "--delay-steps", "3", "--max-steps", "200", "-o", tmp_path / "o")
    assert code == 0, err
    assert "reach-v3" in out and "success" in out
    doc = json.loads((tmp_path / "o" / "results.json").read_text())
    rows = doc["episodes_rows"]
    assert [r["seed"] for r in rows] == [1000, 1001] and all(r["success"] for r in rows)
    # every later inference holds the robot 3 steps (the last may be cut short by a success during the hold)
    assert all(3 * (r["inferences"] - 2) < r["pauses"] <= 3 * (r["inferences"] - 1) for r in rows)
    assert len(doc["queue_trace"]["queue_len"]) == rows[0]["steps"]
    for name in ("success_progress.png", "latency_hist.png", "queue_length.png"):
        assert (tmp_path / "o" / name).read_bytes()[:4] == b"\x89PNG"


def test_record_json_counts_kept_and_failed(run_cli, tmp_path):
    code, out, err = run_cli("record", "--tasks", "reach", "--episodes", "2", "--seed", "7", "--json", "-o", tmp_path / "d")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["n_episodes"] == 2 and doc["fps"] == 80.0
    [t] = doc["per_task"]
    assert t["task"] == "reach-v3" and t["kept"] == 2 and t["failed"] == 0 and t["seeds"] == [7, 8]
    code, out, err = run_cli("stats", tmp_path / "d", "--horizon", "8steps", "--json")
    assert code == 0, err


def test_perturbation_fires_on_the_task_event_and_the_expert_recovers():
    base = dict(tasks=("reach-v3",), episodes=2, protocol="realfast", horizon_steps=4, delay_steps=2, max_steps=300)
    plain = evaluate(EvalConfig(**base))
    moved = evaluate(EvalConfig(**base, perturb="progress:0.5"))
    assert all(r.perturbed_at is not None and r.perturbed_at > 3 for r in moved.rows)
    assert all(r.perturbed_at is None for r in plain.rows)
    assert moved.overall["success_rate"] == 1.0
    assert moved.overall["mean_steps_to_success"] > plain.overall["mean_steps_to_success"]


@pytest.fixture()
def fake_run(tmp_path, run_cli):
    """A RUN directory's cheap parts (policy.json, tokenizer/) and tables built for another tokenizer."""
    from constraints_helpers import trained_tokenizer

    run = tmp_path / "run"
    run.mkdir()
    (run / "policy.json").write_text(json.dumps({"format": 1, "template": "realfast", "horizon_steps": 4}))
    trained_tokenizer(1.0, 0, d=4).save(run / "tokenizer")
    code, _, err = run_cli("build-dp", "--B", "30", "--steps", "4", "--action-dim", "4", "-o", tmp_path / "fastplus-dp")
    assert code == 0, err
    return run, tmp_path / "fastplus-dp"


def test_bad_inputs_are_one_line_errors_with_exit_2(run_cli, fake_run, tmp_path):
    run, other_tables = fake_run
    cases = [
        (("eval", "expert", "--tasks", "pick-plac"), "unknown Meta-World task 'pick-plac'"),
        (("record", "--tasks", "reach,nope", "-o", tmp_path / "r"), "unknown Meta-World task 'nope'"),
        (("eval", run, "--tasks", "reach", "--horizon", "8steps"), "larger than the policy's horizon m = 4"),
        (("eval", run, "--tasks", "reach", "--constraints", other_tables), "tokenizer"),
        (("eval", "expert", "--tasks", "reach", "--protocol", "async"), "unknown protocol"),
        (("eval", "expert", "--tasks", "reach", "--protocol", "realfast", "--execute", "2steps"), "--execute does not apply"),
        (("eval", "expert", "--tasks", "reach", "--protocol", "restricted"), "restricted needs"),
        (("eval", "expert", "--tasks", "reach", "--perturb", "sideways"), "unknown --perturb"),
        (("eval", "expert", "--tasks", "reach", "--delay-steps", "two"), "--delay-steps"),
        (("eval", tmp_path / "missing", "--tasks", "reach"), "neither 'expert' nor a run directory"),
        (("eval", "expert", "--tasks", "reach", "--protocol", "sync", "--delay-steps", "1", "--external-latency", "5"),
         "--external-latency '5'"),
        (("eval", "expert", "--tasks", "reach", "--samples", "4"), "apply to a policy run"),
        (("record", "--tasks", "reach", "--episodes", "1", "--max-steps", "3", "-o", tmp_path / "r"),
         "reach-v3: the expert failed"),
    ]
    for args, needle in cases:
        code, _, err = run_cli(*args)
        assert code == 2, (args, err)
        assert needle in one_error_line(err), (args, err)
    assert not (tmp_path / "r").exists()


def _cli_subprocess(args: list[str], env_extra: dict[str, str], drop: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(env_extra, PYTHONPATH=f"{ROOT}{os.pathsep}{ROOT / 'cli'}", NO_COLOR="1")
    return subprocess.run([sys.executable, "-m", "fasttok_cli.app", *args], env=env, capture_output=True, text=True,
                          timeout=300)


def test_video_renders_an_mp4_or_says_in_one_line_why_not(tmp_path):
    args = ["eval", "expert", "--tasks", "reach", "--episodes", "1", "--max-steps", "20", "--protocol", "realfast",
            "--horizon", "4steps", "--delay-steps", "2", "--video", str(tmp_path / "v"), "-q"]
    # a renderer that cannot work: the one-line error path, on every machine
    bad = _cli_subprocess(args, {"MUJOCO_GL": "bogus"})
    assert bad.returncode == 2
    assert "MuJoCo offscreen renderer" in one_error_line(bad.stderr) and "libosmesa6" in bad.stderr
    assert not (tmp_path / "v").exists()
    # the machine's own renderer (egl, then osmesa): an MP4 with one frame per step, or the same kind of error
    res = _cli_subprocess(args, {}, drop=("MUJOCO_GL", "PYOPENGL_PLATFORM"))
    if res.returncode == 2:
        assert "no MuJoCo offscreen renderer works here" in one_error_line(res.stderr)
        return
    assert res.returncode == 0, res.stderr
    import cv2

    [mp4] = list((tmp_path / "v").glob("*.mp4"))
    cap = cv2.VideoCapture(str(mp4))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, frame = cap.read()
    cap.release()
    assert ok and n == 20 and frame.shape[:2] == (320, 320) and frame.std() > 5


def test_cli_and_sim_bookkeeping_import_no_simulator_or_jax():
    code = ("import sys, fasttok_cli.app, fasttok.sim.evaluate, fasttok.sim.protocols, fasttok.sim.metrics, "
            "fasttok.writers.lerobot; print(sorted(m for m in ('mujoco', 'metaworld', 'jax', 'cv2') if m in sys.modules))")
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{ROOT / 'cli'}")
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"
