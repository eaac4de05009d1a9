"""``fasttok record``: expert demonstrations as LeRobot v3.0, read back through the LeRobot reader."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import LEROBOT_V3

from fasttok.episodes import EXECUTED_KEY
from fasttok.errors import InputError
from fasttok.readers import ReadOptions, open_source
from fasttok.sim.env import INSTRUCTIONS, SimTask
from fasttok.sim.record import DartNoise, RecordConfig, record


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "ds"
    rep = record(RecordConfig(str(out), ("reach-v3", "drawer-close-v3"), episodes=2, seed=4, noise=0.0))
    return out, rep


def test_recording_reads_back_with_states_actions_fps_and_tasks(recorded):
    out, rep = recorded
    assert rep.n_episodes == 4 and [c.kept for c in rep.per_task] == [2, 2]
    acts = open_source(out)
    states = open_source(out, ReadOptions(keys=("observation.state",)))
    assert acts.fps == 80.0 and acts.n_episodes == 4 and acts.dim_names == ["dx", "dy", "dz", "gripper"]
    a_list, s_list = list(acts), list(states)
    assert [a.shape[1] for a in a_list] == [4] * 4 and [s.shape[1] for s in s_list] == [39] * 4
    assert [a.shape[0] for a in a_list] == [s.shape[0] for s in s_list]
    assert all(np.abs(a).max() <= 1.0 for a in a_list)  # the clipped expert action is the label
    want = [INSTRUCTIONS["reach-v3"]] * 2 + [INSTRUCTIONS["drawer-close-v3"]] * 2
    assert list(acts.tasks) == want
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["fps"] == 80 and info["robot_type"] == "sawyer"
    assert info["fasttok"]["recording"]["tasks"][INSTRUCTIONS["reach-v3"]] == "reach-v3"
    stats = json.loads((out / "meta" / "stats.json").read_text())
    assert len(stats["observation.state"]["q99"]) == 39 and len(stats["action"]["q01"]) == 4


def test_recording_matches_the_lerobot_fixture_layout(recorded):
    """LeRobot's own layout, plus one float feature: the executed actions (``action.executed``, 4-d)."""
    out, _ = recorded
    for rel in ("data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet", "meta/tasks.parquet"):
        ours, ref = pq.read_schema(out / rel), pq.read_schema(LEROBOT_V3 / rel)
        kept = [f for f in ours if EXECUTED_KEY not in f.name]
        assert [f.name for f in kept] == ref.names, rel
        assert [f.type for f in kept] == [f.type for f in ref], rel
    data = pq.read_schema(out / "data/chunk-000/file-000.parquet")
    assert data.field(EXECUTED_KEY).type == data.field("action").type
    ours = json.loads((out / "meta" / "info.json").read_text())
    ref = json.loads((LEROBOT_V3 / "meta" / "info.json").read_text())
    assert set(ref) <= set(ours)
    assert ours["features"].pop(EXECUTED_KEY)["shape"] == [4]
    assert {k: (v["dtype"], v["shape"]) for k, v in ours["features"].items()} == \
        {k: (v["dtype"], v["shape"]) for k, v in ref["features"].items()}
    hf = json.loads(pq.read_schema(out / "data/chunk-000/file-000.parquet").metadata[b"huggingface"])
    ref_hf = json.loads(pq.read_schema(LEROBOT_V3 / "data/chunk-000/file-000.parquet").metadata[b"huggingface"])
    assert hf["info"]["features"].pop(EXECUTED_KEY)["feature"]["dtype"] == "float32"
    assert hf["info"]["features"] == ref_hf["info"]["features"]


def test_states_are_the_observations_the_labels_were_taken_at(recorded):
    out, rep = recorded
    a = next(iter(open_source(out)))
    s = next(iter(open_source(out, ReadOptions(keys=("observation.state",)))))
    sim = SimTask("reach-v3")
    obs = sim.reset(rep.per_task[0].seeds[0])
    assert np.allclose(s[0], obs.astype(np.float32))
    for t in range(len(a) - 1):  # replaying the labels (noise 0) retraces the states
        obs, ok = sim.step(a[t])
        assert np.allclose(s[t + 1], obs, atol=1e-5)
    assert sim.step(a[-1])[1]  # and ends in success
    sim.close()
    executed = next(iter(open_source(out, ReadOptions(keys=(EXECUTED_KEY,)))))
    assert np.array_equal(executed, a)  # noise 0: the executed actions are the labels


def test_the_executed_actions_are_what_drove_the_states(tmp_path):
    record(RecordConfig(str(tmp_path / "n"), ("reach-v3",), episodes=1, seed=4, noise=0.2, noise_corr=8.0))
    rep_seed = 4
    labels = next(iter(open_source(tmp_path / "n")))
    executed = next(iter(open_source(tmp_path / "n", ReadOptions(keys=(EXECUTED_KEY,)))))
    states = next(iter(open_source(tmp_path / "n", ReadOptions(keys=("observation.state",)))))
    assert not np.allclose(executed, labels) and np.abs(executed).max() <= 1.0
    sim = SimTask("reach-v3")
    sim.reset(rep_seed)
    for t in range(len(executed) - 1):  # replaying the executed actions (not the labels) retraces the states
        obs, _ = sim.step(executed[t])
        assert np.allclose(states[t + 1, :4], obs[:4], atol=1e-4)  # hand xyz and gripper
    sim.close()


def test_noise_changes_states_not_labels_and_failures_advance_seeds(tmp_path):
    noisy = record(RecordConfig(str(tmp_path / "n"), ("reach-v3",), episodes=1, seed=4, noise=0.3))
    clean = record(RecordConfig(str(tmp_path / "c"), ("reach-v3",), episodes=1, seed=4, noise=0.0))
    sn = next(iter(open_source(tmp_path / "n", ReadOptions(keys=("observation.state",)))))
    sc = next(iter(open_source(tmp_path / "c", ReadOptions(keys=("observation.state",)))))
    assert noisy.per_task[0].seeds == clean.per_task[0].seeds == [4]
    assert not np.allclose(sn[:10], sc[:10])
    # a limit too short for success: failures are skipped (seeds advance) or kept on request
    kept = record(RecordConfig(str(tmp_path / "k"), ("reach-v3",), episodes=2, seed=0, keep_failures=True, max_steps=3))
    assert kept.per_task[0].failed == 2 and kept.n_steps == 6


@pytest.mark.parametrize("tau", [1.0, 8.0, 20.0])
def test_dart_noise_keeps_sigma_and_correlates_over_tau_steps(tau):
    noise = DartNoise(0.1, tau, 4, np.random.default_rng(0))
    n = np.stack([noise.sample() for _ in range(40000)])  # (T, 4)
    assert abs(n.std() - 0.1) < 0.006  # the marginal std is σ whatever τ
    lag1 = np.mean([np.corrcoef(n[:-1, j], n[1:, j])[0, 1] for j in range(4)])
    assert abs(lag1 - (0.0 if tau == 1.0 else np.exp(-1.0 / tau))) < 0.03


def test_correlated_noise_drifts_the_states_further_and_is_validated(tmp_path):
    sn = {}
    for tau in (1.0, 20.0):
        record(RecordConfig(str(tmp_path / f"t{tau}"), ("reach-v3",), episodes=1, seed=4, noise=0.1, noise_corr=tau,
                            max_steps=40, keep_failures=True))
        sn[tau] = next(iter(open_source(tmp_path / f"t{tau}", ReadOptions(keys=("observation.state",)))))
    clean = record(RecordConfig(str(tmp_path / "c"), ("reach-v3",), episodes=1, seed=4, max_steps=40, keep_failures=True))
    sc = next(iter(open_source(tmp_path / "c", ReadOptions(keys=("observation.state",)))))
    assert clean.n_steps == 40
    drift = {tau: float(np.abs(s[:40, :3] - sc[:40, :3]).max()) for tau, s in sn.items()}
    assert drift[20.0] > 2 * drift[1.0] > 0  # the same σ drifts the hand further when correlated
    with pytest.raises(InputError, match="noise-corr"):
        record(RecordConfig(str(tmp_path / "bad"), ("reach-v3",), episodes=1, noise=0.1, noise_corr=0.5))


def test_records_carry_states_and_tasks_through_the_reader_and_convert(recorded, tmp_path):
    from fasttok.writers.lerobot import write_lerobot

    out, _ = recorded
    eps = open_source(out)
    assert eps.tasks == tuple([INSTRUCTIONS["reach-v3"]] * 2 + [INSTRUCTIONS["drawer-close-v3"]] * 2)
    assert eps.state_dim_names is not None and len(eps.state_dim_names) == 39 and eps.state_dim_names[0] == "hand_x"
    recs = list(eps.iter_records())
    assert [(r.actions.shape[1], r.states.shape[1]) for r in recs] == [(4, 39)] * 4
    # a LeRobot → LeRobot conversion keeps states and tasks
    write_lerobot(eps, tmp_path / "copy")
    again = list(open_source(tmp_path / "copy").iter_records())
    assert all(np.array_equal(a.states, b.states) and a.task == b.task for a, b in zip(recs, again))
