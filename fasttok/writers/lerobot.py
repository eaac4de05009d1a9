"""Write :class:`Episodes` as a local LeRobot dataset: v3.0 (the default) or v2.1.

v3.0 layout written by :func:`write_lerobot`::

    meta/info.json        codebase_version "v3.0", fps, features (action with names,
                          timestamp, frame_index, episode_index, index, task_index)
    meta/stats.json       {"action": {min, max, mean, std, count, q01, q10, q50, q90, q99}}
    meta/tasks.parquet    task_index, task (pandas index "task", as LeRobot writes it)
    meta/episodes/chunk-000/file-000.parquet
                          per episode: episode_index, tasks, length, data/chunk_index,
                          data/file_index, dataset_from_index, dataset_to_index,
                          stats/action/*, meta/episodes/chunk_index, meta/episodes/file_index
    data/chunk-000/file-000.parquet
                          action fixed_size_list<float32>[d], timestamp float32 (s),
                          frame_index, episode_index, index, task_index (int64);
                          one row group per episode

Actions are stored as float32, as LeRobot does: reading back gives the source
values rounded to float32 (exact for sources that were float32). Episodes are
renumbered 0..n-1 in iteration order; empty episodes are skipped.

``meta/stats.json`` holds *exact global* statistics over all frames of the
float32-stored actions (numpy's linear-interpolated quantiles over every
value), unlike LeRobot's own writer, which aggregates per-episode quantiles;
``meta/info.json["fasttok"]["stats"]`` says so. Rows holding NaN/inf are left
out of the statistics.

Memory: one episode at a time is converted and appended to the data file
(one row group per episode), plus the per-episode metadata rows. For the
exact quantiles the values (float32-rounded, held as float64) are kept while
they number at most ``in_memory_limit`` (8M values = 64 MB); beyond that the
source is iterated again, usually twice, to locate and gather the order
statistics in bounded memory (see :func:`fasttok.normalize.streamed_quantiles`).

:func:`write_lerobot_v21` writes the v2.1 layout (one parquet per episode in
``data/chunk-{episode_chunk:03d}/``, ``meta/episodes.jsonl``,
``meta/tasks.jsonl``, ``meta/episodes_stats.jsonl``, no quantiles); it exists
so that the v2.1 reader can be tested against the documented layout.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterator, Literal

import numpy as np

from fasttok.artifacts import DirectoryKind, atomic_directory, read_json_or_none, write_json_atomic
from fasttok.episodes import Episodes
from fasttok.errors import InputError
from fasttok.writers import ProgressCallback, WriteResult

QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
DEFAULT_TASK = "unspecified task"
V3_DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
LEROBOT_DIR = DirectoryKind(
    what="LeRobot dataset written by fasttok",
    entries=frozenset({"meta", "data"}),
    is_ours=lambda p: isinstance(i := read_json_or_none(p / "meta" / "info.json"), dict) and "fasttok" in i,
)
"""A dataset directory ``fasttok convert`` wrote (its meta/info.json has a ``fasttok`` block)."""
V21_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"


# ---------------------------------------------------------------- shared pieces


def _episode_tasks(episodes: Episodes, task: str | None) -> Iterator[str]:
    """Task text per yielded episode: ``task`` if given, else the source's metadata["tasks"], else a default."""
    tasks = episodes.metadata.get("tasks") or {}
    ids = list(episodes.metadata.get("episode_ids") or [])
    if episodes.selected is not None and ids:
        ids = [ids[int(i)] for i in sorted(int(s) for s in episodes.selected)]
    pos = 0
    while True:
        if task is not None:
            yield task
        else:
            key = ids[pos] if pos < len(ids) else None
            yield str(tasks.get(key) or tasks.get(str(key)) or DEFAULT_TASK)
        pos += 1


def _iter_float32(episodes: Episodes) -> Iterator[np.ndarray]:
    d = episodes.action_dim
    for i, ep in enumerate(episodes):
        a = np.asarray(ep)
        if a.ndim != 2 or a.shape[1] != d:
            raise InputError(f"episode {i} of {episodes.source} has shape {a.shape}, expected (T, {d})")
        yield a.astype(np.float32)


class _GlobalStats:
    """Exact count/min/max/mean/std and quantiles of float32 actions, finite rows only.

    A thin wrapper over :class:`fasttok.normalize.RunningMoments` (the same
    moment merge as :func:`~fasttok.normalize.compute_norm_stats`), fed one
    episode at a time while the data file is written; it adds the count of
    rows left out for NaN/inf.
    """

    def __init__(self, d: int, in_memory_limit: int) -> None:
        from fasttok.normalize import RunningMoments

        self.d = d
        self.acc = RunningMoments(in_memory_limit)
        self.limit = in_memory_limit
        self.dropped_rows = 0

    @property
    def count(self) -> int:
        return self.acc.count

    def add(self, a32: np.ndarray) -> None:
        a = a32.astype(np.float64)
        ok = np.isfinite(a).all(axis=1)
        if not ok.all():
            self.dropped_rows += int((~ok).sum())
            a = a[ok]
        self.acc.add(a)

    def result(self, episodes: Episodes) -> dict[str, Any]:
        from fasttok.normalize import DEFAULT_GATHER_LIMIT

        if self.acc.count == 0:
            raise InputError(f"{episodes.source}: no finite actions to write")

        def factory() -> Iterator[np.ndarray]:
            for a in _iter_float32(episodes):
                yield a.astype(np.float64)

        qs = self.acc.quantiles(
            factory, tuple(QUANTILES.values()), gather_limit=max(DEFAULT_GATHER_LIMIT, self.limit // 8)
        )
        out = {
            "min": self.acc.lo.tolist(),
            "max": self.acc.hi.tolist(),
            "mean": self.acc.mean.tolist(),
            "std": self.acc.std.tolist(),
            "count": [int(self.acc.count)],
        }
        for name, q in zip(QUANTILES, qs):
            out[name] = np.asarray(q, dtype=np.float64).tolist()
        return out


def _episode_stats(a32: np.ndarray, quantiles: bool) -> dict[str, list]:
    a = a32.astype(np.float64)
    a = a[np.isfinite(a).all(axis=1)]
    if a.shape[0] == 0:
        nan = [float("nan")] * a32.shape[1]
        out = {"min": nan, "max": nan, "mean": nan, "std": nan, "count": [0]}
        if quantiles:
            out.update({k: nan for k in QUANTILES})
        return out
    out = {
        "min": a.min(axis=0).tolist(),
        "max": a.max(axis=0).tolist(),
        "mean": a.mean(axis=0).tolist(),
        "std": a.std(axis=0).tolist(),
        "count": [int(a.shape[0])],
    }
    if quantiles:
        qs = np.quantile(a, list(QUANTILES.values()), axis=0)
        out.update({k: q.tolist() for k, q in zip(QUANTILES, qs)})
    return out


def _action_array(a32: np.ndarray, list_type: str):
    import pyarrow as pa

    t, d = a32.shape
    values = pa.array(a32.reshape(-1), type=pa.float32())
    if list_type == "fixed_size_list":
        return pa.FixedSizeListArray.from_arrays(values, d)
    offsets = pa.array(np.arange(0, (t + 1) * d, d, dtype=np.int64 if list_type == "large_list" else np.int32))
    if list_type == "large_list":
        return pa.LargeListArray.from_arrays(offsets, values)
    return pa.ListArray.from_arrays(offsets, values)


def _frame_table(a32: np.ndarray, episode_index: int, start: int, task_index: int, fps: float, list_type: str):
    import pyarrow as pa

    t = a32.shape[0]
    frames = np.arange(t, dtype=np.int64)
    return pa.table(
        {
            "action": _action_array(a32, list_type),
            "timestamp": pa.array((frames / fps).astype(np.float32)),
            "frame_index": pa.array(frames),
            "episode_index": pa.array(np.full(t, episode_index, dtype=np.int64)),
            "index": pa.array(start + frames),
            "task_index": pa.array(np.full(t, task_index, dtype=np.int64)),
        }
    )


def _features(d: int, names: list[str]) -> dict[str, Any]:
    scalar = {"shape": [1], "names": None}
    return {
        "action": {"dtype": "float32", "shape": [d], "names": list(names)},
        "timestamp": {"dtype": "float32", **scalar},
        "frame_index": {"dtype": "int64", **scalar},
        "episode_index": {"dtype": "int64", **scalar},
        "index": {"dtype": "int64", **scalar},
        "task_index": {"dtype": "int64", **scalar},
    }


def _require_fps(episodes: Episodes) -> float:
    if episodes.fps is None:
        raise InputError(
            f"{episodes.source} records no control rate and a LeRobot dataset needs one",
            hint="pass --fps HZ",
        )
    return float(episodes.fps)


def _fasttok_block(episodes: Episodes, dropped_rows: int) -> dict[str, Any]:
    from fasttok import __version__

    return {
        "written_by": f"fasttok {__version__}",
        "source": episodes.source,
        "source_format": episodes.format,
        "fps_source": episodes.fps_source,
        "stats": "exact global statistics over all frames of the float32 actions (numpy linear quantiles)"
        + (f"; {dropped_rows} row(s) with NaN/inf left out" if dropped_rows else ""),
    }


# ---------------------------------------------------------------- v3.0


def write_lerobot(
    episodes: Episodes,
    out: str | Path,
    *,
    task: str | None = None,
    robot_type: str | None = None,
    on_episode: ProgressCallback | None = None,
    in_memory_limit: int = 8_000_000,
) -> WriteResult:
    """Write ``episodes`` as a LeRobot v3.0 dataset directory at ``out`` (atomically).

    ``task``: one task text for every episode (default: the source's
    ``metadata["tasks"]`` per episode, else ``"unspecified task"``). Needs
    ``episodes.fps`` (InputError otherwise: pass --fps).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    fps = _require_fps(episodes)
    d = episodes.action_dim
    names = list(episodes.dim_names)
    stats = _GlobalStats(d, in_memory_limit)
    task_ids: dict[str, int] = {}
    ep_rows: list[dict[str, Any]] = []
    total = 0
    out = Path(out)
    with atomic_directory(out, LEROBOT_DIR) as tmp:
        data_file = tmp / V3_DATA_PATH.format(chunk_index=0, file_index=0)
        data_file.parent.mkdir(parents=True)
        writer = None
        try:
            for a32, text in zip(_iter_float32(episodes), _episode_tasks(episodes, task)):
                if a32.shape[0] == 0:
                    continue
                ep_index = len(ep_rows)
                t_index = task_ids.setdefault(text, len(task_ids))
                table = _frame_table(a32, ep_index, total, t_index, fps, "fixed_size_list")
                if writer is None:
                    writer = pq.ParquetWriter(data_file, table.schema)
                writer.write_table(table)
                stats.add(a32)
                row: dict[str, Any] = {
                    "episode_index": ep_index,
                    "tasks": [text],
                    "length": int(a32.shape[0]),
                    "data/chunk_index": 0,
                    "data/file_index": 0,
                    "dataset_from_index": total,
                    "dataset_to_index": total + int(a32.shape[0]),
                }
                for k, v in _episode_stats(a32, quantiles=True).items():
                    row[f"stats/action/{k}"] = v
                row["meta/episodes/chunk_index"] = 0
                row["meta/episodes/file_index"] = 0
                ep_rows.append(row)
                total += int(a32.shape[0])
                if on_episode is not None:
                    on_episode(len(ep_rows))
        finally:
            if writer is not None:
                writer.close()
        if not ep_rows:
            raise InputError(f"{episodes.source}: no non-empty episodes to write")

        episodes_file = tmp / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
        episodes_file.parent.mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(ep_rows), episodes_file)

        tasks_table = pa.table(
            {"task_index": pa.array(list(task_ids.values()), pa.int64()), "task": pa.array(list(task_ids), pa.string())}
        )
        # LeRobot reads tasks.parquet with pandas and expects "task" as the index
        pandas_meta = {
            "index_columns": ["task"],
            "column_indexes": [],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
                {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
            ],
        }
        tasks_table = tasks_table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
        pq.write_table(tasks_table, tmp / "meta" / "tasks.parquet")

        write_json_atomic(tmp / "meta" / "stats.json", {"action": stats.result(episodes)})
        info = {
            "codebase_version": "v3.0",
            "robot_type": robot_type,
            "total_episodes": len(ep_rows),
            "total_frames": total,
            "total_tasks": len(task_ids),
            "chunks_size": 1000,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200,
            "fps": fps,
            "splits": {"train": f"0:{len(ep_rows)}"},
            "data_path": V3_DATA_PATH,
            "video_path": None,
            "features": _features(d, names),
            "fasttok": _fasttok_block(episodes, stats.dropped_rows),
        }
        write_json_atomic(tmp / "meta" / "info.json", info)
    notes = ["actions stored as float32", "meta/stats.json: exact global statistics"]
    if stats.dropped_rows:
        notes.append(f"{stats.dropped_rows} row(s) with NaN/inf kept in data, left out of stats")
    return WriteResult(str(out), "lerobot-v3.0", len(ep_rows), total, d, fps, names, notes)


# ---------------------------------------------------------------- v2.1


def write_lerobot_v21(
    episodes: Episodes,
    out: str | Path,
    *,
    chunks_size: int = 1000,
    list_type: Literal["fixed_size_list", "list", "large_list"] = "list",
    task: str | None = None,
    names: Any = "from-episodes",
    on_episode: ProgressCallback | None = None,
) -> WriteResult:
    """Write ``episodes`` in the LeRobot v2.1 layout (one parquet per episode), atomically.

    ``list_type`` picks the arrow type of the action column (the ``datasets``
    library writes ``list``); ``names`` overrides the action feature's
    ``names`` entry verbatim (e.g. ``{"motors": [...]}`` or None).
    """
    fps = _require_fps(episodes)
    if chunks_size < 1:
        raise InputError("chunks_size must be ≥ 1")
    import pyarrow.parquet as pq

    d = episodes.action_dim
    task_ids: dict[str, int] = {}
    ep_lines: list[str] = []
    stat_lines: list[str] = []
    total = 0
    out = Path(out)
    with atomic_directory(out, LEROBOT_DIR) as tmp:
        n = 0
        for a32, text in zip(_iter_float32(episodes), _episode_tasks(episodes, task)):
            if a32.shape[0] == 0:
                continue
            t_index = task_ids.setdefault(text, len(task_ids))
            path = tmp / V21_DATA_PATH.format(episode_chunk=n // chunks_size, episode_index=n)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(_frame_table(a32, n, total, t_index, fps, list_type), path)
            t = int(a32.shape[0])
            ep_lines.append(json.dumps({"episode_index": n, "tasks": [text], "length": t}))
            stat_lines.append(json.dumps({"episode_index": n, "stats": {"action": _episode_stats(a32, quantiles=False)}}))
            total += t
            n += 1
            if on_episode is not None:
                on_episode(n)
        if n == 0:
            raise InputError(f"{episodes.source}: no non-empty episodes to write")
        meta = tmp / "meta"
        meta.mkdir()
        (meta / "episodes.jsonl").write_text("\n".join(ep_lines) + "\n")
        (meta / "episodes_stats.jsonl").write_text("\n".join(stat_lines) + "\n")
        (meta / "tasks.jsonl").write_text("".join(json.dumps({"task_index": i, "task": t}) + "\n" for t, i in task_ids.items()))
        features = _features(d, list(episodes.dim_names))
        if names != "from-episodes":
            features["action"]["names"] = names
        info = {
            "codebase_version": "v2.1",
            "robot_type": None,
            "total_episodes": n,
            "total_frames": total,
            "total_tasks": len(task_ids),
            "total_videos": 0,
            "total_chunks": (n + chunks_size - 1) // chunks_size,
            "chunks_size": chunks_size,
            "fps": fps,
            "splits": {"train": f"0:{n}"},
            "data_path": V21_DATA_PATH,
            "video_path": None,
            "features": features,
        }
        write_json_atomic(meta / "info.json", info)
    return WriteResult(str(out), "lerobot-v2.1", n, total, d, fps, list(episodes.dim_names), ["actions stored as float32"])
