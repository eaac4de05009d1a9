"""Array readers: .npz (both layouts), .npy, plain parquet files and directories."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from fasttok.errors import SourceError
from fasttok.readers import open_source


def _eps(n=3, d=2, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.normal(size=(int(rng.integers(3, 9)), d)) for _ in range(n)]


# ------------------------------------------------------------------ npz


def test_npz_per_episode_keys_in_natural_order(tmp_path):
    eps = _eps(n=12)
    path = tmp_path / "a.npz"
    np.savez(path, **{f"episode_{i}": a for i, a in enumerate(eps)}, fps=np.float64(15), dim_names=np.array(["x", "y"]))
    got = open_source(path)
    assert got.format == "npz" and got.fps == 15.0 and got.dim_names == ["x", "y"]
    assert list(got.episode_labels)[:3] == ["episode_0", "episode_1", "episode_2"]
    assert list(got.episode_labels)[10] == "episode_10"
    assert got.n_episodes == 12 and got.n_steps == sum(len(a) for a in eps)
    for a, b in zip(eps, got, strict=True):
        np.testing.assert_array_equal(a, b)


def test_npz_actions_episode_ends_and_dims(tmp_path):
    eps = _eps(n=4, d=3)
    path = tmp_path / "b.npz"
    np.savez_compressed(path, actions=np.concatenate(eps), episode_ends=np.cumsum([len(a) for a in eps]))
    got = open_source(path, dims=(2, 0))
    assert got.fps is None and got.dim_names == ["a2", "a0"]
    for a, b in zip(eps, got, strict=True):
        np.testing.assert_array_equal(a[:, [2, 0]], b)
    assert open_source(path, fps=30).fps == 30.0


def test_npz_bad_episode_ends(tmp_path):
    path = tmp_path / "c.npz"
    np.savez(path, actions=np.zeros((10, 2)), episode_ends=np.array([4, 9]))
    with pytest.raises(SourceError, match="episode_ends"):
        open_source(path)


def test_npz_dim_names_mismatch_varying_dims_and_1d(tmp_path):
    p1 = tmp_path / "names.npz"
    np.savez(p1, actions=np.zeros((5, 3)), episode_ends=np.array([5]), dim_names=np.array(["a", "b"]))
    with pytest.raises(SourceError, match="2 name"):
        open_source(p1)
    p2 = tmp_path / "vary.npz"
    np.savez(p2, ep0=np.zeros((4, 2)), ep1=np.zeros((4, 3)))
    with pytest.raises(SourceError, match="varying dimension"):
        open_source(p2)
    p3 = tmp_path / "flat.npz"
    np.savez(p3, ep0=np.zeros(4))
    with pytest.raises(SourceError, match=r"a\[:, None\]"):
        open_source(p3)


def test_npz_dims_out_of_range(tmp_path):
    path = tmp_path / "d.npz"
    np.savez(path, ep0=np.zeros((4, 2)))
    with pytest.raises(SourceError, match="2 dimension"):
        open_source(path, dims=(0, 2))


def test_npz_nonfinite(tmp_path):
    a = np.zeros((5, 2))
    a[1, 1] = np.nan
    path = tmp_path / "n.npz"
    np.savez(path, first=np.ones((3, 2)), second=a)
    got = open_source(path)
    assert got.counts.nonfinite_values == 1 and "episode second" in got.warnings[0]
    with pytest.raises(SourceError, match="episode second"):
        open_source(path, strict=True)


# ------------------------------------------------------------------ npy


def test_npy_single_episode(tmp_path):
    a = np.arange(12, dtype=np.float32).reshape(6, 2)
    np.save(tmp_path / "e.npy", a)
    got = open_source(tmp_path / "e.npy")
    assert got.format == "npy" and got.n_episodes == 1 and got.n_steps == 6
    np.testing.assert_array_equal(next(iter(got)), a.astype(np.float64))
    np.save(tmp_path / "bad.npy", np.zeros((2, 3, 4)))
    with pytest.raises(SourceError, match=r"\(T, d\)"):
        open_source(tmp_path / "bad.npy")


# ------------------------------------------------------------------ parquet


def _table(eps, list_type="list"):
    rows = np.concatenate(eps).astype(np.float32)
    d = rows.shape[1]
    values = pa.array(rows.reshape(-1))
    if list_type == "fixed_size_list":
        col = pa.FixedSizeListArray.from_arrays(values, d)
    else:
        col = pa.ListArray.from_arrays(pa.array(np.arange(0, rows.size + 1, d, dtype=np.int32)), values)
    idx = np.concatenate([np.full(len(a), i) for i, a in enumerate(eps)])
    return pa.table({"act": col, "episode_index": pa.array(idx), "speed": pa.array(rows[:, 0].astype(np.float64))})


@pytest.mark.parametrize("list_type", ["list", "fixed_size_list"])
def test_parquet_file_split_by_episode_index_across_row_groups(tmp_path, list_type):
    eps = _eps(n=4, d=3)
    path = tmp_path / "x.parquet"
    pq.write_table(_table(eps, list_type), path, row_group_size=5)  # episodes straddle row groups
    got = open_source(path, keys=("act",))
    assert got.format == "parquet" and got.n_episodes == 4 and got.dim_names == ["act[0]", "act[1]", "act[2]"]
    for a, b in zip(eps, got, strict=True):
        np.testing.assert_array_equal(a.astype(np.float32), b)


def test_parquet_scalar_columns_concatenated_and_unknown_key(tmp_path):
    eps = _eps(n=2, d=2)
    path = tmp_path / "y.parquet"
    pq.write_table(_table(eps), path)
    got = open_source(path, keys=("speed", "act"), dims=(0, 2))
    assert got.dim_names == ["speed", "act[1]"]
    first = next(iter(got))
    np.testing.assert_array_equal(first[:, 0], eps[0][:, 0].astype(np.float32))
    with pytest.raises(SourceError) as err:
        open_source(path)  # default key 'action' absent
    assert "act" in str(err.value) and "speed" in str(err.value)


def test_parquet_directory_one_episode_per_file(tmp_path):
    eps = _eps(n=3, d=2)
    for i, a in enumerate(eps):
        pq.write_table(pa.table({"action": pa.array(a.tolist(), pa.list_(pa.float64()))}), tmp_path / f"part{i + 8}.parquet")
    got = open_source(tmp_path)
    assert got.n_episodes == 3
    # natural order: part8, part9, part10
    for a, b in zip(eps, got, strict=True):
        np.testing.assert_array_equal(a, b)


def test_parquet_varying_row_length(tmp_path):
    path = tmp_path / "v.parquet"
    pq.write_table(pa.table({"action": pa.array([[1.0, 2.0], [3.0]])}), path)
    with pytest.raises(SourceError, match="varying dimension"):
        open_source(path)


def test_parquet_nonfinite_counted_on_selected_dims(tmp_path):
    eps = _eps(n=2, d=2)
    eps[1][0, 1] = np.nan
    path = tmp_path / "nan.parquet"
    pq.write_table(_table(eps), path)
    got = open_source(path, keys=("act",))
    assert got.counts.nonfinite_values == 1 and "episode 1" in got.warnings[0]
    assert open_source(path, keys=("act",), dims=(0,)).counts.nonfinite_values == 0
    with pytest.raises(SourceError, match="episode 1"):
        open_source(path, keys=("act",), strict=True)


# ------------------------------------------------------------------ empty sources


@pytest.mark.parametrize(
    "save",
    [
        lambda p: np.savez(p / "e.npz", ep0=np.zeros((0, 3))),
        lambda p: np.savez(p / "e.npz", actions=np.zeros((0, 3))),
        lambda p: np.save(p / "e.npy", np.zeros((0, 3))),
    ],
)
def test_zero_steps_is_an_empty_dataset(tmp_path, save):
    save(tmp_path)
    (path,) = list(tmp_path.iterdir())
    with pytest.raises(SourceError, match=r"holds no steps \(empty dataset"):
        open_source(path)


def test_empty_npz_through_the_cli(tmp_path, run_cli):
    np.savez(tmp_path / "e.npz", ep0=np.zeros((0, 3)))
    code, _out, err = run_cli("stats", tmp_path / "e.npz", "--horizon", "5steps")
    assert code == 2
    (line,) = err.strip().splitlines()
    assert line.startswith("fasttok: error:") and "holds no steps (empty dataset" in line
    assert "normalization" not in line


def test_nonfinite_warning_says_chunks_are_dropped(tmp_path):
    a = np.zeros((5, 2))
    a[1, 1] = np.nan
    np.savez(tmp_path / "n.npz", first=a)
    (warning,) = open_source(tmp_path / "n.npz").warnings
    assert "stats/train drop the chunks" in warning and "rows" not in warning


def test_npz_actions_are_decompressed_once_when_small(tmp_path, monkeypatch):
    import fasttok.readers.npz as arrays

    eps = _eps(n=5, d=3, seed=4)
    path = tmp_path / "cache.npz"
    np.savez_compressed(path, actions=np.concatenate(eps), episode_ends=np.cumsum([len(a) for a in eps]))
    loads = []
    real = arrays._load_npz_value
    monkeypatch.setattr(arrays, "_load_npz_value", lambda p, k: loads.append(k) or real(p, k))

    got = open_source(path)  # opening validates: one pass
    for _ in range(3):  # e.g. stats passes, then windowing
        for a, b in zip(eps, got, strict=True):
            np.testing.assert_array_equal(a, b)
    assert loads.count("actions") == 1
    assert not next(iter(got)).flags.writeable  # the cached array is shared, so read-only

    # above the cache size the member is streamed on every pass, never loaded whole (bounded memory)
    monkeypatch.setattr(arrays, "NPZ_CACHE_BYTES", 64)
    loads.clear()
    big = open_source(path)
    for _ in range(3):
        for a, b in zip(eps, big, strict=True):
            np.testing.assert_array_equal(a, b)
    assert loads.count("actions") == 0


def test_npz_per_episode_with_string_tasks_and_scalars(tmp_path):
    eps = _eps(n=3)
    path = tmp_path / "tasks.npz"
    np.savez(path, **{f"ep{i}": a for i, a in enumerate(eps)}, tasks=np.array(["pick", "place", "push"]),
             robot=np.array("arm"), seed=np.int64(7), fps=np.float64(10))
    got = open_source(path)
    assert list(got.episode_labels) == ["ep0", "ep1", "ep2"] and got.fps == 10.0
    assert dict(zip(got.episode_labels, got.tasks)) == {"ep0": "pick", "ep1": "place", "ep2": "push"}
    assert got.metadata["npz_extra_arrays"] == ["robot", "seed", "tasks"]
    for a, b in zip(eps, got, strict=True):
        np.testing.assert_array_equal(a, b)

    one = tmp_path / "one_task.npz"
    np.savez(one, ep0=eps[0], ep1=eps[1], task=np.array("wipe"))
    assert open_source(one).tasks == ("wipe", "wipe")

    odd = tmp_path / "odd.npz"
    np.savez(odd, ep0=eps[0], ep1=eps[1], tasks=np.array(["a", "b", "c"]))
    got = open_source(odd)
    assert got.tasks is None and any("not used as tasks" in w for w in got.warnings)

    # the per-episode tasks reach a LeRobot export
    from fasttok.writers.lerobot import _episode_tasks

    assert [t for t, _ in zip(_episode_tasks(open_source(path), None), range(3))] == ["pick", "place", "push"]
