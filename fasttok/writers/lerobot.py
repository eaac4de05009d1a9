"""Write episodes as a local LeRobot dataset: v3.0 (the default) or v2.1.

v3.0 layout written by :func:`write_lerobot` / :func:`write_lerobot_records`
(the layout LeRobot 0.6.1 writes; ``tests/fixtures/metaworld-lerobot-v3`` is
the reference)::

    meta/info.json        codebase_version "v3.0", fps, features (observation.state
                          when states are given, action with names, timestamp,
                          frame_index, episode_index, index, task_index)
    meta/stats.json       {"observation.state": {...}, "action": {min, max, mean, std,
                          count, q01, q10, q50, q90, q99}}
    meta/tasks.parquet    task_index, task (pandas index "task", as LeRobot writes it)
    meta/episodes/chunk-000/file-000.parquet
                          per episode: episode_index, tasks, length, data/chunk_index,
                          data/file_index, dataset_from_index, dataset_to_index,
                          stats/<feature>/* for every feature, meta/episodes/chunk_index,
                          meta/episodes/file_index
    data/chunk-000/file-000.parquet
                          observation.state fixed_size_list<float32>[s] (when given),
                          action fixed_size_list<float32>[d], timestamp float32 (s),
                          frame_index, episode_index, index, task_index (int64);
                          one row group per episode; the "huggingface" schema
                          metadata LeRobot's ``datasets`` writer adds

Actions and states are stored as float32, as LeRobot does: reading back gives
the source values rounded to float32 (exact for sources that were float32).
Episodes are renumbered 0..n-1 in iteration order; empty episodes are skipped.
Each episode has one task text; tasks are numbered in order of first use.

``meta/stats.json`` holds *exact global* statistics of ``action`` and
``observation.state`` over all frames (numpy's linear-interpolated quantiles
over every value), unlike LeRobot's own writer, which aggregates per-episode
quantiles (and also lists the index columns there); ``meta/info.json
["fasttok"]["stats"]`` says so. Rows holding NaN/inf are left out of the
statistics.

Memory: one episode at a time is converted and appended to the data file
(one row group per episode), plus the per-episode metadata rows. For the
exact quantiles the values (float32-rounded, held as float64) are kept while
they number at most ``in_memory_limit`` (8M values = 64 MB) per feature;
beyond that the source is iterated again, usually twice, to locate and gather
the order statistics in bounded memory (see
:func:`fasttok.normalize.streamed_quantiles`).

The statistics are :mod:`fasttok.writers.lerobot_stats`. The v2.1 layout (a
test fixture for the v2.1 reader) is written by
:func:`fasttok.testing.lerobot_v21.write_lerobot_v21`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from fasttok.artifacts import DirectoryKind, atomic_directory, read_json_or_none, write_json_atomic
from fasttok.episodes import Episodes
from fasttok.errors import InputError
from fasttok.writers import ProgressCallback, WriteResult
from fasttok.writers.lerobot_stats import GlobalStats, episode_stats

DEFAULT_TASK = "unspecified task"
STATE_KEY = "observation.state"
V3_DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
LEROBOT_DIR = DirectoryKind(
    what="LeRobot dataset written by fasttok",
    entries=frozenset({"meta", "data"}),
    is_ours=lambda p: isinstance(i := read_json_or_none(p / "meta" / "info.json"), dict) and "fasttok" in i,
)
"""A dataset directory fasttok wrote (its meta/info.json has a ``fasttok`` block)."""
V21_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
_INDEX_COLUMNS = ("frame_index", "episode_index", "index", "task_index")


@dataclass(frozen=True)
class FrameRecord:
    """One episode to write: ``actions`` (T, d), ``states`` (T, s) or None, its task text (None: default).

    Anything with these three attributes works (``fasttok.episodes.EpisodeRecord`` does).
    """

    actions: np.ndarray
    states: np.ndarray | None = None
    task: str | None = None


RecordFactory = Callable[[], Iterable[Any]]
"""Returns a fresh iterable of records (objects with ``actions``, ``states``, ``task``)."""


# ---------------------------------------------------------------- shared pieces


def _episode_tasks(episodes: Episodes, task: str | None) -> Iterator[str]:
    """Task text per yielded episode: ``task`` if given, else the source's ``Episodes.tasks``, else a default."""
    tasks = episodes.tasks or ()
    pos = 0
    while True:
        if task is not None:
            yield task
        else:
            yield str((tasks[pos] if pos < len(tasks) else None) or DEFAULT_TASK)
        pos += 1


def _iter_float32(episodes: Episodes) -> Iterator[np.ndarray]:
    d = episodes.action_dim
    for i, ep in enumerate(episodes):
        a = np.asarray(ep)
        if a.ndim != 2 or a.shape[1] != d:
            raise InputError(f"episode {i} of {episodes.source} has shape {a.shape}, expected (T, {d})")
        yield a.astype(np.float32)


def _iter_checked(factory: RecordFactory, d: int, s: int | None, source: str) -> Iterator[tuple[np.ndarray, np.ndarray | None, str]]:
    """(actions float32 (T, d), states float32 (T, s) or None, task text) per record, shapes checked."""
    for i, rec in enumerate(factory()):
        a = np.asarray(rec.actions)
        if a.ndim != 2 or a.shape[1] != d:
            raise InputError(f"episode {i} of {source} has action shape {a.shape}, expected (T, {d})")
        st = None
        if s is not None:
            if rec.states is None:
                raise InputError(f"episode {i} of {source} has no states while the others have {s}-d states")
            st = np.asarray(rec.states)
            if st.shape != (a.shape[0], s):
                raise InputError(f"episode {i} of {source} has state shape {st.shape}, expected ({a.shape[0]}, {s})")
            st = st.astype(np.float32)
        yield a.astype(np.float32), st, str(rec.task) if rec.task else DEFAULT_TASK


def _list_array(a32: np.ndarray, list_type: str):
    import pyarrow as pa

    t, d = a32.shape
    values = pa.array(a32.reshape(-1), type=pa.float32())
    if list_type == "fixed_size_list":
        return pa.FixedSizeListArray.from_arrays(values, d)
    offsets = pa.array(np.arange(0, (t + 1) * d, d, dtype=np.int64 if list_type == "large_list" else np.int32))
    if list_type == "large_list":
        return pa.LargeListArray.from_arrays(offsets, values)
    return pa.ListArray.from_arrays(offsets, values)


def _frame_table(
    a32: np.ndarray,
    episode_index: int,
    start: int,
    task_index: int,
    fps: float,
    list_type: str,
    s32: np.ndarray | None = None,
):
    import pyarrow as pa

    t = a32.shape[0]
    frames = np.arange(t, dtype=np.int64)
    columns: dict[str, Any] = {}
    if s32 is not None:
        columns[STATE_KEY] = _list_array(s32, list_type)
    columns.update(
        {
            "action": _list_array(a32, list_type),
            "timestamp": pa.array((frames / fps).astype(np.float32)),
            "frame_index": pa.array(frames),
            "episode_index": pa.array(np.full(t, episode_index, dtype=np.int64)),
            "index": pa.array(start + frames),
            "task_index": pa.array(np.full(t, task_index, dtype=np.int64)),
        }
    )
    return pa.table(columns)


def _features(d: int, names: list[str], state_names: Sequence[str] | None = None) -> dict[str, Any]:
    scalar = {"shape": [1], "names": None}
    out: dict[str, Any] = {}
    if state_names is not None:
        out[STATE_KEY] = {"dtype": "float32", "shape": [len(state_names)], "names": list(state_names)}
    out.update(
        {
            "action": {"dtype": "float32", "shape": [d], "names": list(names)},
            "timestamp": {"dtype": "float32", **scalar},
            "frame_index": {"dtype": "int64", **scalar},
            "episode_index": {"dtype": "int64", **scalar},
            "index": {"dtype": "int64", **scalar},
            "task_index": {"dtype": "int64", **scalar},
        }
    )
    return out


def _huggingface_metadata(features: dict[str, Any]) -> bytes:
    """The ``huggingface`` schema metadata the ``datasets`` library writes (LeRobot 0.6.1's data files carry it)."""
    hf: dict[str, Any] = {}
    for key, f in features.items():
        value = {"dtype": f["dtype"], "_type": "Value"}
        hf[key] = {"feature": value, "length": int(f["shape"][0]), "_type": "List"} if key in (STATE_KEY, "action") else value
    return json.dumps({"info": {"features": hf}}).encode()


def _require_fps(episodes: Episodes) -> float:
    if episodes.fps is None:
        raise InputError(
            f"{episodes.source} records no control rate and a LeRobot dataset needs one",
            hint="pass --fps HZ",
        )
    return float(episodes.fps)


def _fasttok_block(source: str, source_format: str, fps_source: str, dropped_rows: int) -> dict[str, Any]:
    from fasttok import __version__

    return {
        "written_by": f"fasttok {__version__}",
        "source": source,
        "source_format": source_format,
        "fps_source": fps_source,
        "stats": "exact global statistics over all frames of the float32 actions and states (numpy linear quantiles)"
        + (f"; {dropped_rows} row(s) with NaN/inf left out" if dropped_rows else ""),
    }


def _write_tasks_parquet(path: Path, task_ids: dict[str, int]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table(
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
    pq.write_table(table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()}), path)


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
    per-episode tasks, else ``"unspecified task"``). States are written as
    ``observation.state`` when the source carries them (``iter_records()``
    with ``state_dim_names``). Needs ``episodes.fps`` (InputError otherwise:
    pass --fps).
    """
    fps = _require_fps(episodes)
    state_names = getattr(episodes, "state_dim_names", None)
    if state_names is not None and hasattr(episodes, "iter_records"):

        def factory() -> Iterator[FrameRecord]:
            for rec in episodes.iter_records():
                yield FrameRecord(rec.actions, rec.states, task if task is not None else rec.task)

    else:
        state_names = None

        def factory() -> Iterator[FrameRecord]:
            for a, text in zip(episodes, _episode_tasks(episodes, task)):
                yield FrameRecord(np.asarray(a), None, text)

    return write_lerobot_records(
        factory,
        out,
        fps=fps,
        action_names=list(episodes.dim_names),
        state_names=state_names,
        source=episodes.source,
        source_format=episodes.format,
        fps_source=episodes.fps_source,
        robot_type=robot_type,
        on_episode=on_episode,
        in_memory_limit=in_memory_limit,
    )


def write_lerobot_records(
    records: RecordFactory,
    out: str | Path,
    *,
    fps: float,
    action_names: Sequence[str],
    state_names: Sequence[str] | None = None,
    source: str = "<records>",
    source_format: str = "records",
    fps_source: str = "given",
    robot_type: str | None = None,
    extra_info: dict[str, Any] | None = None,
    on_episode: ProgressCallback | None = None,
    in_memory_limit: int = 8_000_000,
) -> WriteResult:
    """Write episode records (actions, optional states, task text) as a LeRobot v3.0 dataset at ``out``.

    ``records()`` returns a fresh iterable each call (it is iterated again
    only when a feature holds more than ``in_memory_limit`` values).
    ``fps`` in Hz; ``state_names`` (one per state dimension) turns on the
    ``observation.state`` feature. ``extra_info`` is merged into
    ``meta/info.json["fasttok"]`` (e.g. how a recording was made). Atomic.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not fps or fps <= 0:
        raise InputError(f"a LeRobot dataset needs a positive fps, got {fps}")
    d = len(action_names)
    s = None if state_names is None else len(state_names)
    features = _features(d, list(action_names), state_names)
    hf_meta = _huggingface_metadata(features)
    stats = {"action": GlobalStats(d, in_memory_limit)}
    if s is not None:
        stats[STATE_KEY] = GlobalStats(s, in_memory_limit)
    task_ids: dict[str, int] = {}
    ep_rows: list[dict[str, Any]] = []
    total = 0
    out = Path(out)
    with atomic_directory(out, LEROBOT_DIR) as tmp:
        data_file = tmp / V3_DATA_PATH.format(chunk_index=0, file_index=0)
        data_file.parent.mkdir(parents=True)
        writer = None
        try:
            for a32, s32, text in _iter_checked(records, d, s, source):
                t = int(a32.shape[0])
                if t == 0:
                    continue
                ep_index = len(ep_rows)
                t_index = task_ids.setdefault(text, len(task_ids))
                table = _frame_table(a32, ep_index, total, t_index, fps, "fixed_size_list", s32)
                if writer is None:
                    writer = pq.ParquetWriter(data_file, table.schema.with_metadata({b"huggingface": hf_meta}))
                writer.write_table(table.replace_schema_metadata({b"huggingface": hf_meta}))
                stats["action"].add(a32)
                if s32 is not None:
                    stats[STATE_KEY].add(s32)
                row: dict[str, Any] = {
                    "episode_index": ep_index,
                    "tasks": [text],
                    "length": t,
                    "data/chunk_index": 0,
                    "data/file_index": 0,
                    "dataset_from_index": total,
                    "dataset_to_index": total + t,
                }
                per_feature = {"action": a32}
                if s32 is not None:
                    per_feature = {STATE_KEY: s32, "action": a32}
                per_feature["timestamp"] = np.arange(t, dtype=np.float64) / fps
                per_feature.update(
                    {k: table.column(k).to_numpy().astype(np.float64) for k in _INDEX_COLUMNS}
                )
                for key, values in per_feature.items():
                    for k, v in episode_stats(values, quantiles=True).items():
                        row[f"stats/{key}/{k}"] = v
                row["meta/episodes/chunk_index"] = 0
                row["meta/episodes/file_index"] = 0
                ep_rows.append(row)
                total += t
                if on_episode is not None:
                    on_episode(len(ep_rows))
        finally:
            if writer is not None:
                writer.close()
        if not ep_rows:
            raise InputError(f"{source}: no non-empty episodes to write")

        episodes_file = tmp / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
        episodes_file.parent.mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(ep_rows), episodes_file)
        _write_tasks_parquet(tmp / "meta" / "tasks.parquet", task_ids)

        def values_of(which: int) -> Callable[[], Iterator[np.ndarray]]:
            def gen() -> Iterator[np.ndarray]:
                for item in _iter_checked(records, d, s, source):
                    if item[0].shape[0]:
                        yield item[which]  # type: ignore[misc]

            return gen

        stats_json: dict[str, Any] = {}
        if s is not None:
            stats_json[STATE_KEY] = stats[STATE_KEY].result(values_of(1), source)
        stats_json["action"] = stats["action"].result(values_of(0), source)
        write_json_atomic(tmp / "meta" / "stats.json", stats_json)
        dropped = stats["action"].dropped_rows
        block = _fasttok_block(source, source_format, fps_source, dropped)
        block.update(extra_info or {})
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
            "features": features,
            "fasttok": block,
        }
        write_json_atomic(tmp / "meta" / "info.json", info)
    notes = ["actions stored as float32", "meta/stats.json: exact global statistics"]
    if s is not None:
        notes[0] = "actions and states stored as float32"
    if dropped:
        notes.append(f"{dropped} row(s) with NaN/inf kept in data, left out of stats")
    return WriteResult(str(out), "lerobot-v3.0", len(ep_rows), total, d, fps, list(action_names), notes)
