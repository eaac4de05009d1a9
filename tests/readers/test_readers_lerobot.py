"""LeRobot reader: the real-writer v3.0 fixture, v2.1 datasets built to the documented layout, errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from fasttok.episodes import from_arrays
from fasttok.errors import SourceError
from fasttok.normalize import NormStats
from fasttok.readers import ReadOptions, open_source
from fasttok.testing.lerobot_v21 import write_lerobot_v21
from fasttok.writers.lerobot import write_lerobot

FIXTURE = Path(__file__).parents[1] / "fixtures" / "metaworld-lerobot-v3"


def _direct(key: str = "action") -> dict[int, np.ndarray]:
    table = pq.read_table(FIXTURE / "data" / "chunk-000" / "file-000.parquet", columns=[key, "episode_index"])
    values = np.asarray(table.column(key).to_pylist(), dtype=np.float64)
    ep = table.column("episode_index").to_numpy()
    return {int(e): values[ep == e] for e in np.unique(ep)}


def _episodes(n: int = 5, d: int = 3, seed: int = 0, fps: float | None = 20.0):
    rng = np.random.default_rng(seed)
    arrays = [rng.normal(size=(int(rng.integers(4, 12)), d)) for _ in range(n)]
    return arrays, from_arrays(arrays, fps=fps, dim_names=[f"j{i}" for i in range(d)])


# ------------------------------------------------------------------ v3.0 fixture


def test_fixture_reads_exactly():
    eps = open_source(FIXTURE)
    meta = pq.read_table(FIXTURE / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert eps.format == "lerobot-v3.0"
    assert eps.fps == 80.0 and eps.fps_source == "meta/info.json"
    assert eps.dim_names == ["dx", "dy", "dz", "gripper"]
    assert eps.n_episodes == 30 == len(meta)
    arrays = list(eps)
    assert len(arrays) == 30
    assert [a.shape[0] for a in arrays] == [r["length"] for r in meta]
    assert [a.shape[0] for a in arrays] == [r["dataset_to_index"] - r["dataset_from_index"] for r in meta]
    assert eps.n_steps == sum(r["length"] for r in meta) == 1663
    direct = _direct()
    assert eps.episode_ids == tuple(range(30))
    for i, a in enumerate(arrays):
        assert a.dtype == np.float64 and a.shape[1] == 4
        np.testing.assert_array_equal(a, direct[i])
    # a second pass re-reads the same values
    np.testing.assert_array_equal(next(iter(eps)), arrays[0])


def test_fixture_metadata_tasks_and_stats():
    eps = open_source(FIXTURE)
    tasks = dict(zip(eps.episode_ids, eps.tasks))
    assert tasks[0] == "pick-place-v3" and tasks[10] == "push-v3" and tasks[29] == "reach-v3"
    stats = json.loads((FIXTURE / "meta" / "stats.json").read_text())["action"]
    got = eps.source_stats.stats
    for k in ("min", "max", "mean", "std", "q01", "q99"):
        assert got[k] == stats[k]
    assert got["count"] == [1663]
    ns = NormStats.from_lerobot_stats(got, names=eps.dim_names)
    assert ns.dim == 4 and ns.count == 1663
    assert eps.counts.nonfinite_values == 0 and eps.warnings == []


def test_fixture_keys_concatenated_then_dims():
    eps = open_source(FIXTURE, ReadOptions(keys=("action", "observation.state"), dims=(0, 3, 4, 42)))
    assert eps.dim_names == ["dx", "gripper", "observation.state[0]", "observation.state[38]"]
    a = next(iter(eps))
    act, state = _direct("action")[0], _direct("observation.state")[0]
    np.testing.assert_array_equal(a, np.concatenate([act, state], axis=1)[:, [0, 3, 4, 42]])
    stats = json.loads((FIXTURE / "meta" / "stats.json").read_text())
    assert eps.source_stats.stats["max"] == [
        stats["action"]["max"][0], stats["action"]["max"][3], stats["observation.state"]["max"][0], stats["observation.state"]["max"][38]
    ]


def test_unknown_and_non_float_key_list_float_features():
    with pytest.raises(SourceError) as err:
        open_source(FIXTURE, keys=("actions",))
    assert "observation.state" in str(err.value) and "action" in str(err.value)
    with pytest.raises(SourceError, match="not a float feature"):
        open_source(FIXTURE, keys=("index",))


def test_dims_out_of_range():
    with pytest.raises(SourceError, match="4 dimension"):
        open_source(FIXTURE, dims=(0, 4))


def test_missing_data_file(tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(FIXTURE, root)
    (root / "data" / "chunk-000" / "file-000.parquet").unlink()
    with pytest.raises(SourceError, match="missing"):
        open_source(root)


def test_empty_dataset(tmp_path):
    root = tmp_path / "empty"
    (root / "meta").mkdir(parents=True)
    info = json.loads((FIXTURE / "meta" / "info.json").read_text())
    info.update(total_episodes=0, total_frames=0)
    (root / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(SourceError, match="no episodes"):
        open_source(root)


# ------------------------------------------------------------------ v3.0 writer round trip


def test_written_v3_reads_back_with_exact_global_stats(tmp_path):
    src = open_source(FIXTURE)
    res = write_lerobot(src, tmp_path / "out")
    assert res.n_episodes == 30 and res.n_steps == 1663
    back = open_source(tmp_path / "out")
    assert back.format == "lerobot-v3.0" and back.fps == 80.0 and back.dim_names == src.dim_names
    for a, b in zip(src, back, strict=True):
        np.testing.assert_array_equal(a, b)
    assert dict(zip(back.episode_ids, back.tasks))[15] == "push-v3"
    schema = pq.read_schema(tmp_path / "out" / "data" / "chunk-000" / "file-000.parquet")
    assert pa.types.is_fixed_size_list(schema.field("action").type)
    assert schema.field("action").type.value_type == pa.float32()
    stats = json.loads((tmp_path / "out" / "meta" / "stats.json").read_text())["action"]
    allv = np.concatenate(list(src))
    np.testing.assert_allclose(stats["q01"], np.quantile(allv, 0.01, axis=0))
    np.testing.assert_allclose(stats["q50"], np.quantile(allv, 0.50, axis=0))
    np.testing.assert_allclose(stats["std"], allv.std(axis=0))
    assert stats["count"] == [1663]
    assert round(stats["q01"][0], 2) == -1.31  # the exact global value, not LeRobot's aggregated -0.60
    info = json.loads((tmp_path / "out" / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and "exact global" in info["fasttok"]["stats"]
    tasks = pq.read_table(tmp_path / "out" / "meta" / "tasks.parquet").to_pylist()
    assert [t["task"] for t in tasks] == ["pick-place-v3", "push-v3", "reach-v3"]


def test_v3_writer_rounds_to_float32_and_streams_stats(tmp_path):
    arrays, eps = _episodes(n=4, d=2, seed=3)
    write_lerobot(eps, tmp_path / "o", in_memory_limit=10)  # forces the streamed quantile passes
    back = list(open_source(tmp_path / "o"))
    for a, b in zip(arrays, back, strict=True):
        np.testing.assert_array_equal(b, a.astype(np.float32).astype(np.float64))
    stats = json.loads((tmp_path / "o" / "meta" / "stats.json").read_text())["action"]
    allv = np.concatenate(back)
    np.testing.assert_allclose(stats["q99"], np.quantile(allv, 0.99, axis=0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(stats["q10"], np.quantile(allv, 0.10, axis=0), rtol=0, atol=1e-12)


# ------------------------------------------------------------------ v2.1 (built to the documented layout)


@pytest.mark.parametrize("list_type", ["fixed_size_list", "list", "large_list"])
def test_v21_two_chunks(tmp_path, list_type):
    arrays, eps = _episodes(n=5, d=3)
    write_lerobot_v21(eps, tmp_path / "v21", chunks_size=3, list_type=list_type, task="stack blocks")
    root = tmp_path / "v21"
    assert (root / "data" / "chunk-000" / "episode_000002.parquet").is_file()
    assert (root / "data" / "chunk-001" / "episode_000004.parquet").is_file()
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["total_chunks"] == 2 and info["codebase_version"] == "v2.1"
    t = pq.read_schema(root / "data" / "chunk-001" / "episode_000003.parquet").field("action").type
    assert {"fixed_size_list": pa.types.is_fixed_size_list, "list": pa.types.is_list, "large_list": pa.types.is_large_list}[list_type](t)
    back = open_source(root)
    assert back.format == "lerobot-v2.1" and back.fps == 20.0 and back.n_episodes == 5
    assert back.dim_names == ["j0", "j1", "j2"]
    for a, b in zip(arrays, back, strict=True):
        np.testing.assert_array_equal(b, a.astype(np.float32).astype(np.float64))
    assert dict(zip(back.episode_ids, back.tasks)) == {i: "stack blocks" for i in range(5)}
    # v2.1 has no stats.json: the per-episode stats are aggregated, without quantiles
    stats = back.source_stats.stats
    allv = np.concatenate(list(back))
    np.testing.assert_allclose(stats["mean"], allv.mean(axis=0), rtol=1e-9)
    np.testing.assert_allclose(stats["std"], allv.std(axis=0), rtol=1e-9)
    np.testing.assert_allclose(stats["min"], allv.min(axis=0))
    assert "q01" not in stats and "episodes_stats" in back.source_stats.where


@pytest.mark.parametrize(
    "names, expected",
    [
        ({"motors": ["shoulder", "elbow", "wrist"]}, ["shoulder", "elbow", "wrist"]),
        ([["a", "b"], ["c"]], ["a", "b", "c"]),
        (None, ["action[0]", "action[1]", "action[2]"]),
        (["only", "two"], ["action[0]", "action[1]", "action[2]"]),
    ],
)
def test_v21_feature_names_forms(tmp_path, names, expected):
    _, eps = _episodes(n=2, d=3)
    write_lerobot_v21(eps, tmp_path / "ds", names=names)
    assert open_source(tmp_path / "ds").dim_names == expected


def test_v21_missing_episode_file(tmp_path):
    _, eps = _episodes(n=4)
    write_lerobot_v21(eps, tmp_path / "ds", chunks_size=2)
    (tmp_path / "ds" / "data" / "chunk-001" / "episode_000003.parquet").unlink()
    with pytest.raises(SourceError, match=r"1 of 4 data file\(s\) missing"):
        open_source(tmp_path / "ds")


def test_v21_damaged_episodes_meta_names_the_line(tmp_path):
    _, eps = _episodes(n=3)
    write_lerobot_v21(eps, tmp_path / "ds")
    meta = tmp_path / "ds" / "meta" / "episodes.jsonl"
    lines = meta.read_text().splitlines()
    lines[1] = lines[1][:-3]  # line 2 cut short
    meta.write_text("\n".join(lines) + "\n")
    with pytest.raises(SourceError, match=r"episodes\.jsonl \(line 2\)"):
        open_source(tmp_path / "ds")


def test_v21_varying_dimension(tmp_path):
    _, eps = _episodes(n=3, d=3)
    root = tmp_path / "ds"
    write_lerobot_v21(eps, root)
    path = root / "data" / "chunk-000" / "episode_000001.parquet"
    table = pq.read_table(path)
    short = pa.array([row[:2] for row in table.column("action").to_pylist()], type=pa.list_(pa.float32()))
    pq.write_table(table.set_column(0, "action", short), path)
    with pytest.raises(SourceError, match="dimension 2"):
        open_source(root)


def test_nonfinite_counted_or_refused(tmp_path):
    arrays, _ = _episodes(n=3, d=2)
    arrays[1][2, 0] = np.nan
    arrays[1][3, 1] = np.inf
    write_lerobot_v21(from_arrays(arrays, fps=10.0), tmp_path / "ds")
    eps = open_source(tmp_path / "ds")
    assert eps.counts.nonfinite_values == 2
    assert len(eps.warnings) == 1 and "episode 1" in eps.warnings[0]
    got = list(eps)[1]
    assert np.isnan(got[2, 0]) and np.isinf(got[3, 1])  # rows kept as-is
    with pytest.raises(SourceError, match="episode 1"):
        open_source(tmp_path / "ds", strict=True)
    # dims that avoid the bad values are clean
    assert open_source(tmp_path / "ds", dims=(0,)).counts.nonfinite_values == 1


def test_dataset_without_rows_holds_no_steps(tmp_path):
    root = tmp_path / "empty"
    (root / "meta").mkdir(parents=True)
    info = json.loads((FIXTURE / "meta" / "info.json").read_text())
    info.update(total_episodes=0, total_frames=0)
    (root / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(SourceError, match=r"holds no steps \(empty dataset"):
        open_source(root)
