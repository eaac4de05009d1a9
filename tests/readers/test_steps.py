"""``open_steps``: rows [start, end) of one episode as a source of one episode (a worker's share of it)."""

from __future__ import annotations

import numpy as np
import pytest

from fasttok.errors import SourceError
from fasttok.readers import ReadOptions, open_steps


def _episode(n: int = 1500) -> np.ndarray:
    return np.cumsum(np.random.default_rng(4).standard_normal((n, 3)), axis=0)


def test_npy_reads_only_the_range_and_its_blocks_count_from_the_range_start(tmp_path):
    a = _episode()
    path = tmp_path / "one.npy"
    np.save(path, a)
    eps = open_steps(path, ReadOptions(dims=(0, 2), fps=10.0), 0, 512, 1100)
    assert eps.n_steps == 588 and eps.fps == 10.0 and eps.metadata["steps"] == (512, 1100)
    np.testing.assert_array_equal(next(iter(eps)), a[512:1100][:, [0, 2]])
    assert [len(b) for _, b in eps.iter_blocks(256)] == [256, 256, 76]
    tail = open_steps(path, ReadOptions(), 0, 1024, 5000)  # cut at the episode's end
    np.testing.assert_array_equal(next(iter(tail)), a[1024:])
    with pytest.raises(SourceError, match="outside its 1500 steps"):
        open_steps(path, ReadOptions(), 0, 1500, 1600)


def test_a_reader_without_seeking_cuts_the_opened_episode(tmp_path):
    a = _episode()
    states = np.arange(len(a) * 2, dtype=np.float64).reshape(-1, 2)
    path = tmp_path / "one.npz"
    np.savez(path, actions=a, states=states, episode_ends=np.array([len(a)]), tasks=np.array(["wipe"]),
             fps=np.array(10.0))
    eps = open_steps(path, ReadOptions(), 0, 512, 1100)
    np.testing.assert_array_equal(next(iter(eps)), a[512:1100])
    assert [len(b) for _, b in eps.iter_blocks(256)] == [256, 256, 76] and eps.n_steps == 588
    rec = next(eps.iter_records())
    np.testing.assert_array_equal(rec.states, states[512:1100])
    assert rec.task == "wipe" and eps.tasks == ("wipe",)
