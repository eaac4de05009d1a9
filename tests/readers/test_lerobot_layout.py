"""LeRobot v3.0 layout written by ``convert``: data files split at a size, chunks, consistent metadata, --workers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import LEROBOT_V3

from fasttok.readers import open_source
from fasttok.testing.data import sine_episodes
from fasttok.writers.lerobot import write_lerobot
from fasttok.writers.lerobot_files import Layout, next_file


def _npz(path: Path, n: int = 40, seed: int = 0, states: bool = False) -> Path:
    eps = sine_episodes(np.random.default_rng(seed), n, 5, lo=20, hi=120)
    arrays = {"actions": np.concatenate(eps), "episode_ends": np.cumsum([len(e) for e in eps]), "fps": np.array(10.0),
              "tasks": np.array([f"task {i % 3}" for i in range(n)])}
    if states:
        arrays["states"] = np.random.default_rng(seed + 1).normal(size=(len(arrays["actions"]), 3))
    np.savez(path, **arrays)
    return path


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def check_consistent(root: Path) -> list[Path]:
    """Every meta/episodes row agrees with the data files; returns the data files in order."""
    info = json.loads((root / "meta" / "info.json").read_text())
    meta = sorted(root.glob("meta/episodes/chunk-*/file-*.parquet"))
    rows = [r for m in meta for r in pq.read_table(m).to_pylist()]
    assert [r["episode_index"] for r in rows] == list(range(info["total_episodes"]))
    files: list[Path] = []
    end = 0
    for r in rows:
        assert r["dataset_from_index"] == end and r["dataset_to_index"] == end + r["length"]
        end = r["dataset_to_index"]
        f = root / info["data_path"].format(chunk_index=r["data/chunk_index"], file_index=r["data/file_index"])
        if not files or files[-1] != f:
            assert f not in files  # an episode's file follows the previous one's: files never interleave
            files.append(f)
        t = pq.read_table(f, columns=["episode_index", "index", "frame_index"])
        sel = np.asarray(t.column("episode_index")) == r["episode_index"]
        assert int(sel.sum()) == r["length"]  # the whole episode is in its file
        idx = np.asarray(t.column("index"))[sel]
        np.testing.assert_array_equal(idx, np.arange(r["dataset_from_index"], r["dataset_to_index"]))
        np.testing.assert_array_equal(np.asarray(t.column("frame_index"))[sel], np.arange(r["length"]))
    assert end == info["total_frames"]
    on_disk = sorted(root.glob("data/chunk-*/file-*.parquet"))
    assert sorted(files) == on_disk
    # numbering: file-000, 001, ... per chunk, a new chunk after chunks_size files
    expect = [(0, 0)]
    while len(expect) < len(files):
        expect.append(next_file(*expect[-1], info["chunks_size"]))
    assert [root / info["data_path"].format(chunk_index=c, file_index=i) for c, i in expect] == files
    return files


def test_a_small_file_size_gives_several_consistent_files_with_the_same_stats(tmp_path):
    src = open_source(_npz(tmp_path / "a.npz"))
    one = write_lerobot(src, tmp_path / "one")
    many = write_lerobot(src, tmp_path / "many", data_file_mb=0.02, chunks_size=3)
    assert len(check_consistent(tmp_path / "one")) == 1
    files = check_consistent(tmp_path / "many")
    assert len(files) >= 7 and any("chunk-002" in str(f) for f in files)
    layout = Layout.of(5, None, 0.02, 3)
    for f in files:  # within the size, except a file of one episode, which may exceed it alone
        n = pq.read_metadata(f).num_rows
        eps = len(set(pq.read_table(f, columns=["episode_index"]).column(0).to_pylist()))
        assert n * layout.frame_bytes < layout.limit_bytes or eps == 1
    assert (one.n_episodes, one.n_steps) == (many.n_episodes, many.n_steps) == (40, src.n_steps)
    s1 = json.loads((tmp_path / "one" / "meta" / "stats.json").read_text())
    s2 = json.loads((tmp_path / "many" / "meta" / "stats.json").read_text())
    assert s1 == s2
    info = json.loads((tmp_path / "many" / "meta" / "info.json").read_text())
    assert info["data_files_size_in_mb"] == 0.02 and info["chunks_size"] == 3
    info = json.loads((tmp_path / "one" / "meta" / "info.json").read_text())
    assert info["data_files_size_in_mb"] == 100 and isinstance(info["data_files_size_in_mb"], int)  # as LeRobot
    assert info["chunks_size"] == 1000
    back1, back2 = open_source(tmp_path / "one"), open_source(tmp_path / "many")
    assert back1.tasks == back2.tasks
    for a, b in zip(back1, back2, strict=True):
        np.testing.assert_array_equal(a, b)


def test_streamed_quantiles_over_the_files_equal_the_in_memory_ones(tmp_path):
    src = open_source(_npz(tmp_path / "a.npz", states=True))
    write_lerobot(src, tmp_path / "mem", data_file_mb=0.02)
    write_lerobot(src, tmp_path / "streamed", data_file_mb=0.02, in_memory_limit=50)
    a = json.loads((tmp_path / "mem" / "meta" / "stats.json").read_text())
    b = json.loads((tmp_path / "streamed" / "meta" / "stats.json").read_text())
    assert set(a) == {"observation.state", "action"} and a == b


def test_the_fields_are_those_lerobot_writes(tmp_path):
    """Column names and types of the data and meta/episodes files equal the LeRobot 0.6.1 fixture's."""
    src = open_source(LEROBOT_V3)
    write_lerobot(src, tmp_path / "mw", data_file_mb=0.05)
    ours = sorted((tmp_path / "mw").glob("meta/episodes/*/*.parquet"))[0]
    theirs = next(LEROBOT_V3.glob("meta/episodes/*/*.parquet"))
    assert pq.read_schema(ours).names == pq.read_schema(theirs).names
    data_ours = pq.read_schema(sorted((tmp_path / "mw").glob("data/*/*.parquet"))[0])
    data_theirs = pq.read_schema(next(LEROBOT_V3.glob("data/*/*.parquet")))
    assert [(f.name, f.type) for f in data_ours] == [(f.name, f.type) for f in data_theirs]
    info = json.loads((tmp_path / "mw" / "meta" / "info.json").read_text())
    ref = json.loads((LEROBOT_V3 / "meta" / "info.json").read_text())
    assert set(ref) <= set(info) and info["data_path"] == ref["data_path"]
    assert len(check_consistent(tmp_path / "mw")) > 1


@pytest.mark.parametrize("states", [False, True])
def test_convert_workers_2_writes_the_same_bytes_as_workers_1(run_cli, tmp_path, states):
    src = _npz(tmp_path / "a.npz", n=60, states=states)
    outs = {}
    for w in (1, 2, 3):
        out = tmp_path / f"w{w}"
        code, _, err = run_cli("convert", src, "-o", out, "--data-file-size-mb", "0.03", "--workers", w)
        assert code == 0, err
        outs[w] = _files(out)
    assert sum(1 for k in outs[1] if k.startswith("data/")) >= 5
    assert outs[1] == outs[2] == outs[3]  # every file, byte for byte (info.json and stats.json included)


def test_convert_size_and_workers_options_are_checked(run_cli, tmp_path):
    src = _npz(tmp_path / "a.npz", n=3)
    code, _, err = run_cli("convert", src, "-o", tmp_path / "o", "--data-file-size-mb", "0")
    assert code == 2 and "--data-file-size-mb must be > 0" in err and not (tmp_path / "o").exists()
    code, _, err = run_cli("convert", src, "-o", tmp_path / "o.npz", "--workers", "2")
    assert code == 2 and "--workers applies to LeRobot output only" in err


# ---------------------------------------------------------------- reading several files in shards


def test_multi_file_stats_json_is_identical_for_1_2_and_3_workers(run_cli, tmp_path):
    src = open_source(_npz(tmp_path / "a.npz", n=60))
    write_lerobot(src, tmp_path / "ds", data_file_mb=0.03)
    assert len(list((tmp_path / "ds").glob("data/*/*.parquet"))) >= 5
    outs = {}
    for w in (1, 2, 3):
        code, out, err = run_cli("stats", tmp_path / "ds", "--horizon", "1s", "--json", "--workers", w)
        assert code == 0, err
        outs[w] = json.loads(out)
        outs[w].pop("engine", None)
    assert outs[1]["results"][0]["n_chunks"] > 0
    assert outs[1] == outs[2] == outs[3]  # floats included


def test_a_shard_opens_only_its_data_files(tmp_path):
    from fasttok.parallel import Engine
    from fasttok.parallel.tasks import shard_refs
    from fasttok.readers import ReadOptions
    from fasttok.readers.lerobot_shards import open_positions

    write_lerobot(open_source(_npz(tmp_path / "a.npz", n=60, states=True)), tmp_path / "ds", data_file_mb=0.03)
    root = tmp_path / "ds"
    files = sorted(root.glob("data/*/*.parquet"))
    full = open_source(root)
    refs = shard_refs(root, ReadOptions(), full.count(), Engine("local", 2))
    assert len(refs) == len(files)  # one shard per data file
    seen = []
    for ref, f in zip(refs, files):
        part = open_positions(root, ReadOptions(), ref.positions)
        assert part is not None and part.n_steps == pq.read_metadata(f).num_rows  # that file's rows only
        seen.extend(part.iter_records())
    want = list(full.iter_records())
    assert [r.episode_id for r in seen] == [r.episode_id for r in want]
    assert [r.task for r in seen] == [r.task for r in want]
    for a, b in zip(seen, want, strict=True):
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_array_equal(a.states, b.states)
    # positions across files, not whole files: the same episodes as the subset of the whole dataset
    picked = [0, 5, 17, 40, 59]
    part = refs[0].__class__(str(root), ReadOptions(), tuple(picked)).open()
    for a, b in zip(part, full.subset(picked, "x"), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_meta_that_disagrees_with_the_data_falls_back_to_the_whole_dataset(tmp_path):
    from fasttok.parallel.tasks import SourceRef
    from fasttok.readers import ReadOptions
    from fasttok.readers.lerobot_shards import open_positions

    write_lerobot(open_source(_npz(tmp_path / "a.npz", n=30)), tmp_path / "ds", data_file_mb=0.03)
    meta = sorted((tmp_path / "ds").glob("meta/episodes/*/*.parquet"))[0]
    table = pq.read_table(meta)
    lengths = table.column("length").to_pylist()
    lengths[1] += 1  # the meta claims one frame more than the data holds
    pq.write_table(table.set_column(table.schema.get_field_index("length"), "length",
                                    pyarrow_array(lengths)), meta)
    assert open_positions(tmp_path / "ds", ReadOptions(), (0, 1, 2)) is None
    full = open_source(tmp_path / "ds")
    got = SourceRef(str(tmp_path / "ds"), ReadOptions(), (0, 1, 2)).open()
    for a, b in zip(got, full.subset([0, 1, 2], "x"), strict=True):
        np.testing.assert_array_equal(a, b)


def pyarrow_array(values):
    import pyarrow as pa

    return pa.array(values, pa.int64())


def test_v21_shards_open_only_their_episode_files_and_are_not_quadratic(tmp_path):
    import time

    from fasttok.readers import ReadOptions
    from fasttok.readers.lerobot_shards import open_positions
    from fasttok.testing.lerobot_v21 import write_lerobot_v21

    eps = sine_episodes(np.random.default_rng(3), 400, 3, lo=5, hi=9)
    from fasttok.episodes import from_arrays

    write_lerobot_v21(from_arrays(eps, fps=10.0), tmp_path / "v21", chunks_size=100)
    full = open_source(tmp_path / "v21")
    part = open_positions(tmp_path / "v21", ReadOptions(), (7, 8, 399))
    assert part is not None and part.n_episodes == 3
    for a, b in zip(part, full.subset([7, 8, 399], "x"), strict=True):
        np.testing.assert_array_equal(a, b)
    # opening 4x the episodes takes about 4x the time (linear), not 16x
    write_lerobot_v21(from_arrays(eps[:100], fps=10.0), tmp_path / "small", chunks_size=100)
    t0 = time.perf_counter()
    open_source(tmp_path / "small")
    t_small = time.perf_counter() - t0
    t0 = time.perf_counter()
    open_source(tmp_path / "v21")
    t_big = time.perf_counter() - t0
    assert t_big < 10 * t_small + 0.5


def test_convert_workers_plans_from_the_readers_counts_without_reading_the_rows(tmp_path):
    from dataclasses import replace

    from fasttok.parallel import Engine, Runner
    from fasttok.parallel.tasks import SourceRef
    from fasttok.readers import ReadOptions
    from fasttok.writers.lerobot import _episode_records, planned_episodes
    from fasttok.writers.lerobot_parallel import _read_plan

    src = _npz(tmp_path / "a.npz", n=30, states=True)
    episodes = open_source(src)
    for task in (None, "pick"):  # the plan equals the one a pass over the records finds
        assert planned_episodes(episodes, task) == _read_plan(_episode_records(episodes, task)[0])
    reads = []

    def counted(factory):
        def wrapped(*args):
            reads.append(1)
            return factory(*args)
        return wrapped

    watched = replace(episodes, iter_factory=counted(episodes.iter_factory),
                      record_factory=counted(episodes.record_factory), block_factory=None)
    with Runner(Engine("local", 2)) as runner:
        write_lerobot(watched, tmp_path / "w2", data_file_mb=0.01, runner=runner,
                      source_ref=SourceRef(str(src), ReadOptions()))
    assert reads == []  # the workers reopen the file; this process read no row to plan the files
    write_lerobot(episodes, tmp_path / "w1", data_file_mb=0.01)
    assert _files(tmp_path / "w1") == _files(tmp_path / "w2")
    for other in (LEROBOT_V3, tmp_path / "w1"):  # LeRobot's open pass knows its lengths too
        eps = open_source(other)
        assert planned_episodes(eps, None) == _read_plan(_episode_records(eps, None)[0])
