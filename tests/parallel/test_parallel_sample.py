"""Train's chunk sample: seeded per episode position, the same in one process and in shards (--workers)."""

from __future__ import annotations

import json

import numpy as np

from fasttok.fitting import sample_chunks, training_sample
from fasttok.normalize import compute_norm_stats
from fasttok.parallel import Engine, Runner
from fasttok.readers import ReadOptions, open_source
from fasttok.testing.data import sine_episodes


def _npz(path, seed: int = 1, n: int = 40):
    eps = sine_episodes(np.random.default_rng(seed), n, 4, lo=10, hi=90)
    eps[5][3, 1] = np.nan  # windows over this row are dropped, counted
    np.savez(path, actions=np.concatenate(eps), episode_ends=np.cumsum([len(e) for e in eps]), fps=np.array(10.0))
    return path


def test_the_sample_is_the_same_in_one_process_and_in_two_workers(tmp_path):
    path = _npz(tmp_path / "a.npz")
    eps = open_source(path)
    one = training_sample(eps, 5, max_chunks=300, seed=3)
    with Runner(Engine("local", 2)) as runner:
        two = training_sample(eps, 5, max_chunks=300, seed=3, runner=runner, source_path=path,
                              read_options=ReadOptions())
    assert one.sample.n_windows > 300 and one.sample.n_nonfinite_dropped > 0
    assert one.sample.chunks.shape == (300, 5, 4)
    np.testing.assert_array_equal(one.sample.chunks, two.sample.chunks)
    np.testing.assert_array_equal(one.norm.q01, two.norm.q01)
    assert (one.sample.n_windows, one.sample.n_clipped, one.sample.n_nonfinite_dropped) == (
        two.sample.n_windows, two.sample.n_clipped, two.sample.n_nonfinite_dropped)


def test_all_windows_in_order_when_they_fit_and_a_seeded_subset_when_not():
    eps = sine_episodes(np.random.default_rng(2), 12, 3, lo=10, hi=60)
    norm = compute_norm_stats(eps)
    every = sample_chunks(eps, 6, norm, max_chunks=10_000)
    windows = np.concatenate([np.lib.stride_tricks.sliding_window_view(norm.normalize(e)[0], 6, axis=0)
                              .transpose(0, 2, 1) for e in eps])
    np.testing.assert_array_equal(every.chunks, windows)
    some = sample_chunks(eps, 6, norm, max_chunks=40, seed=1)
    again = sample_chunks(eps, 6, norm, max_chunks=40, seed=1)
    other = sample_chunks(eps, 6, norm, max_chunks=40, seed=2)
    assert some.chunks.shape == (40, 6, 3) and some.n_windows == len(windows)
    np.testing.assert_array_equal(some.chunks, again.chunks)
    assert not np.array_equal(some.chunks, other.chunks)
    rows = {w.tobytes(): i for i, w in enumerate(windows)}
    picked = [rows[c.tobytes()] for c in some.chunks]
    assert picked == sorted(picked)  # in source order, each a real window


def test_train_json_is_identical_for_1_and_2_workers_when_it_subsamples(run_cli, tmp_path):
    src = _npz(tmp_path / "b.npz", seed=4)
    outs = []
    for w in (1, 2):
        code, out, err = run_cli("train", src, "--horizon", "500ms", "--vocab-size", "300", "-o", tmp_path / f"t{w}",
                                 "--max-train-chunks", "200", "--json", "--workers", w)
        assert code == 0, err
        res = json.loads(out)
        res.pop("output")
        res.pop("engine", None)
        outs.append(res)
    assert outs[0]["n_train_chunks_used"] == 200 < outs[0]["n_train_windows"]
    assert outs[0] == outs[1]
