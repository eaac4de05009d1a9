"""Episode records: states and tasks from LeRobot v3.0 and npz, next to unchanged action iteration."""

from __future__ import annotations

import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import LEROBOT_V3

from fasttok.episodes import from_arrays
from fasttok.errors import SourceError
from fasttok.readers import open_source


def test_lerobot_records_hold_states_and_tasks():
    eps = open_source(LEROBOT_V3)
    assert eps.state_dim == 39 and len(eps.state_dim_names) == 39
    assert eps.episode_ids == tuple(range(30))
    assert set(eps.tasks) == {"pick-place-v3", "push-v3", "reach-v3"}
    recs = list(eps.iter_records())
    assert len(recs) == 30
    for rec, acts, task in zip(recs, eps, eps.tasks):
        assert np.array_equal(rec.actions, acts)  # iteration of actions unchanged
        assert rec.states.shape == (len(acts), 39) and rec.task == task
    # the data agrees with the file (first row of episode 0)
    table = pq.read_table(LEROBOT_V3 / "data/chunk-000/file-000.parquet", columns=["observation.state"])
    assert np.allclose(recs[0].states[0], np.asarray(table.column(0)[0].as_py()))


def test_lerobot_subset_keeps_tasks_aligned():
    eps = open_source(LEROBOT_V3)
    sub = eps.subset([5, 1], "x")
    recs = list(sub.iter_records())
    assert [r.episode_id for r in recs] == [1, 5] == list(sub.episode_ids)
    assert [r.task for r in recs] == list(sub.tasks) == [eps.tasks[1], eps.tasks[5]]


def test_lerobot_tasks_from_task_index_when_meta_lacks_them(tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(LEROBOT_V3, root)
    meta = root / "meta/episodes/chunk-000/file-000.parquet"
    t = pq.read_table(meta)
    pq.write_table(t.drop(["tasks"]), meta)
    eps = open_source(root)
    assert eps.tasks == open_source(LEROBOT_V3).tasks
    assert [r.task for r in eps.iter_records()][:2] == list(eps.tasks[:2])


def test_lerobot_state_key_errors():
    with pytest.raises(SourceError, match="state-key"):
        open_source(LEROBOT_V3, state_key="observation.nothing")
    with pytest.raises(SourceError, match="also an action"):
        open_source(LEROBOT_V3, keys=("action", "observation.state"), state_key="observation.state")
    # the state as actions: then there is no separate state
    eps = open_source(LEROBOT_V3, keys=("observation.state",))
    assert eps.state_dim_names is None and eps.action_dim == 39


def test_npz_states_and_tasks(tmp_path):
    p = tmp_path / "d.npz"
    acts, states = np.random.rand(30, 2), np.random.rand(30, 3)
    np.savez(p, actions=acts, states=states, episode_ends=np.array([10, 30]), tasks=np.array(["push it", "reach"]))
    eps = open_source(p)
    recs = list(eps.iter_records())
    assert eps.tasks == ("push it", "reach") and eps.state_dim == 3
    assert np.array_equal(recs[1].states, states[10:]) and np.array_equal(recs[1].actions, acts[10:])
    assert [r.task for r in recs] == ["push it", "reach"]
    np.savez(p, actions=acts, states=states[:5], episode_ends=np.array([10, 30]))
    with pytest.raises(SourceError, match="one row per action step"):
        open_source(p)
    with pytest.raises(SourceError, match="state-key"):
        open_source(p, state_key="obs")


def test_npz_without_states_yields_records_without_them(tmp_path):
    p = tmp_path / "d.npz"
    np.savez(p, actions=np.random.rand(12, 2), episode_ends=np.array([12]))
    eps = open_source(p)
    (rec,) = list(eps.iter_records())
    assert eps.state_dim_names is None and rec.states is None and eps.tasks is None


def test_from_arrays_records():
    eps = from_arrays([np.zeros((4, 2)), np.ones((3, 2))], states=[np.zeros((4, 5)), np.ones((3, 5))], tasks=["a", "b"])
    recs = list(eps.subset([1], "x").iter_records())
    assert len(recs) == 1 and recs[0].task == "b" and recs[0].states.shape == (3, 5)
