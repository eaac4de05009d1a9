"""A real policy end to end: ``fasttok record`` → a tiny trained run → ``fasttok eval RUN`` (Policy through the planner)."""

from __future__ import annotations

import json

import jax  # noqa: F401  the policy extra: a missing one must fail, not skip
import pytest

from fasttok.sim.record import RecordConfig, record


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A tiny realfast run (m = 4) trained for a few steps on recorded reach-v3 demonstrations."""
    from fasttok.policy.config import train_config
    from fasttok.policy.train import main

    root = tmp_path_factory.mktemp("simpolicy")
    record(RecordConfig(str(root / "demos"), ("reach-v3",), episodes=2, seed=0, noise=0.1))
    main(train_config("tiny", data=str(root / "demos"), out=str(root / "run"), horizon="4steps", steps=20,
                      batch_size=8, checkpoint_every=20))
    return root / "run"


def test_eval_runs_a_trained_policy_under_realfast_and_sync(run, run_cli):
    code, out, err = run_cli("eval", run, "--tasks", "reach", "--episodes", "1", "--max-steps", "24",
                             "--protocol", "realfast", "--delay-steps", "2", "--json")
    assert code == 0, err
    doc = json.loads(out)
    o = doc["overall"]
    assert doc["planner"] == "policy" and doc["horizon_steps"] == 4 and doc["constraint_mode"] == "exact"
    assert doc["samples"] == 4 and doc["temperature"] == 0.0  # the default decode: beam search, 4 beams
    assert o["initial_wait_steps"] == 2.0 and o["pauses"] == 0.0  # d = 2 ≤ m = 4 keeps the queue fed
    assert o["inferences"] == 12 and o["tokens_per_inference"] > 0 and o["latency_ms"]["max"] > 0
    # sync executes s ≤ the 2m steps of a no-prefix plan; a larger --horizon is refused in one line
    code, out, err = run_cli("eval", run, "--tasks", "reach", "--episodes", "1", "--max-steps", "12",
                             "--protocol", "sync", "--horizon", "6steps", "--delay-steps", "1", "--json")
    assert code == 0, err
    assert json.loads(out)["execute_steps"] == 6
    code, out, err = run_cli("eval", run, "--tasks", "reach", "--episodes", "1", "--max-steps", "12",
                             "--protocol", "realfast", "--delay-steps", "2", "--samples", "1", "--json")
    assert code == 0, err
    assert json.loads(out)["samples"] == 1  # greedy on request
    code, _, err = run_cli("eval", run, "--tasks", "reach", "--protocol", "realfast", "--horizon", "5steps")
    assert code == 2 and "larger than the policy's horizon m = 4" in err
    code, _, err = run_cli("eval", run, "--tasks", "reach", "--protocol", "sync", "--horizon", "9steps")
    assert code == 2 and "a plan holds 8 steps" in err


def test_a_sampled_episode_depends_on_its_seed_only_and_a_grid_reuses_the_loaded_policy(run, run_cli, tmp_path):
    """τ > 0: the policy is reseeded per episode from its layout seed, so seed 1001's episode is the same when
    run after seed 1000 (in a grid over N, on one loaded policy) as when run alone."""
    args = ("eval", run, "--tasks", "reach", "--max-steps", "10", "--protocol", "realfast", "--delay-steps", "2",
            "--temperature", "1.0")
    code, _, err = run_cli(*args, "--episodes", "2", "--grid", "samples=1,2", "-o", tmp_path / "g", "-q")
    assert code == 0, err
    grid = json.loads((tmp_path / "g" / "results.json").read_text())
    assert [p["point"] for p in grid["points"]] == [{"samples": 1}, {"samples": 2}]
    code, _, err = run_cli(*args, "--samples", "2", "--seed", "1001", "--episodes", "1", "-o", tmp_path / "s", "-q")
    assert code == 0, err
    [alone] = json.loads((tmp_path / "s" / "results.json").read_text())["episodes_rows"]
    after = grid["points"][1]["episodes_rows"][1]
    for row in (alone, after):
        for k in ("latency_ms_mean", "latency_ms_max", "latencies_ms"):
            row.pop(k)
    assert after["seed"] == 1001 and after["inferences"] > 1 and after == alone


def test_eval_defaults_to_the_tasks_the_run_was_trained_on(run, run_cli, tmp_path):
    """Without --tasks a RUN is evaluated on the Meta-World tasks its training instructions name (policy.json
    keeps them), not on MT10; a run without them falls back to MT10, one whose instructions name no task is
    refused in one line."""
    import shutil

    from fasttok.sim.env import tasks_for_instructions
    from fasttok.sim.evaluate import default_tasks

    meta = json.loads((run / "policy.json").read_text())
    assert meta["instructions"] == ["reach the goal position"]  # what record wrote for reach-v3
    code, out, err = run_cli("eval", run, "--episodes", "1", "--max-steps", "8", "--protocol", "realfast",
                             "--delay-steps", "2", "--json")
    assert code == 0, err
    assert json.loads(out)["tasks"] == ["reach-v3"]
    assert tasks_for_instructions(["push the puck to the goal", "hammer", None, "wave hello", "reach-v3"]) == [
        "push-v3", "hammer-v3", "reach-v3"]
    old = tmp_path / "old"
    shutil.copytree(run, old)
    for key, value in ((None, None), ("instructions", ["wave hello"])):
        doc = dict(meta)
        doc.pop("instructions")
        if key:
            doc[key] = value
        (old / "policy.json").write_text(json.dumps(doc))
        if key is None:
            assert default_tasks(str(old))[:2] == ("reach-v3", "push-v3")  # MT10, as before runs kept them
    code, _, err = run_cli("eval", old, "--episodes", "1")
    assert code == 2 and "name no Meta-World task" in err and "--tasks" in err and len(err.strip().splitlines()) == 1
    (old / "policy.json").write_text(json.dumps({**doc, "fps": 10.0}))  # what no --tasks can fix is said first
    for extra in ((), ("--tasks", "reach")):
        code, _, err = run_cli("eval", old, "--episodes", "1", *extra)
        assert code == 2 and "trained at 10 Hz, Meta-World runs at 80 Hz" in err and len(err.strip().splitlines()) == 1
    assert default_tasks("expert")[0] == "reach-v3"


def test_a_run_on_recorded_demos_sees_relative_state_features_and_takes_the_raw_observation(run):
    """`fasttok record` names its states, so `auto` trains on Meta-World's relative features; the Policy still
    takes the simulator's 39-D observation and extends it itself, exactly as training did."""
    import numpy as np

    from fasttok.errors import InputError
    from fasttok.policy import Policy
    from fasttok.sim.env import STATE_NAMES, SimTask
    from fasttok.state_features import METAWORLD_RELATIVE, METAWORLD_STATE_NAMES

    assert STATE_NAMES == METAWORLD_STATE_NAMES
    doc = json.loads((run / "policy.json").read_text())
    assert doc["state_features"] == "metaworld-relative" and doc["state_dim"] == 54
    assert doc["state_shift_m"] == 0.03 == doc["train"]["state_shift"]  # the preset's scene shift acted
    names = json.loads((run / "norm_stats.json").read_text())["states"]["names"]
    assert names[:39] == list(STATE_NAMES) and names[39] == "obj0_minus_hand_x" and len(names) == 54
    pol = Policy.load(run)
    assert pol.state_dim == 39 and pol.neutral_state().shape == (39,)
    obs = SimTask("reach").reset(5)
    want, _ = pol.bundle.state_stats.normalize(METAWORLD_RELATIVE.apply(obs))
    assert np.array_equal(pol._state(obs), want) and want.shape == (54,)
    out = pol.infer(obs, "reach the goal")
    assert out.actions.shape == (4, 4)
    with pytest.raises(InputError, match="the state has 54 dimension"):
        pol.infer(METAWORLD_RELATIVE.apply(obs), "reach the goal")
