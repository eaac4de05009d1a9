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
    meta/episodes/chunk-XXX/file-XXX.parquet
                          per episode: episode_index, tasks, length, data/chunk_index,
                          data/file_index, dataset_from_index, dataset_to_index (global
                          frame indices, end exclusive), stats/<feature>/* for every
                          feature, meta/episodes/chunk_index, meta/episodes/file_index
    data/chunk-XXX/file-XXX.parquet
                          observation.state fixed_size_list<float32>[s] (when given),
                          action fixed_size_list<float32>[d], timestamp float32 (s),
                          frame_index, episode_index, index, task_index (int64);
                          whole episodes per file and per row group; the "huggingface"
                          schema metadata LeRobot's ``datasets`` writer adds

Data files are split at ``data_files_size_in_mb`` (``data_file_mb``, default
100 as LeRobot) and grouped ``chunks_size`` (1000) files per chunk directory;
the rule and the row groups are :mod:`fasttok.writers.lerobot_files`.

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

Memory (bounded, whatever the source's size): episodes stream in one at a
time and are written a row group (about 131k frames) at a time; what is kept
is per episode: its meta/episodes row (about 1 KB at d = 8) and its block
moments. The quantiles are computed after the files are written, from the
files: in memory up to ``in_memory_limit`` values (8M = 64 MB) per feature,
else in streamed passes (usually two or three) that read one row group at a
time (see :func:`fasttok.normalize.streamed_quantiles`). With ``--workers``
(a ``runner``) the files are written by the workers
(:mod:`fasttok.writers.lerobot_parallel`) and the quantile passes run one
task per data file; the output is byte-identical to one process's.

The statistics are :mod:`fasttok.writers.lerobot_stats`. The v2.1 layout (a
test fixture for the v2.1 reader) is written by
:func:`fasttok.testing.lerobot_v21.write_lerobot_v21`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from fasttok.artifacts import DirectoryKind, atomic_directory, read_json_or_none, write_json_atomic
from fasttok.episodes import Episodes
from fasttok.errors import InputError
from fasttok.writers import ProgressCallback, WriteResult
from fasttok.writers.lerobot_files import DEFAULT_CHUNKS_SIZE, DEFAULT_DATA_FILE_MB, V3_DATA_PATH

DEFAULT_TASK = "unspecified task"
STATE_KEY = "observation.state"
LEROBOT_DIR = DirectoryKind(
    what="LeRobot dataset written by fasttok",
    entries=frozenset({"meta", "data"}),
    is_ours=lambda p: isinstance(i := read_json_or_none(p / "meta" / "info.json"), dict) and "fasttok" in i,
)
"""A dataset directory fasttok wrote (its meta/info.json has a ``fasttok`` block)."""
V21_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"


@dataclass(frozen=True)
class FrameRecord:
    """One episode to write: ``actions`` (T, d), ``states`` (T, s) or None, its task text (None: default).

    Anything with these three attributes works (``fasttok.episodes.EpisodeRecord`` does). ``extra``: more
    per-step float features by name, each (T, k) (e.g. ``action.executed``); written when the writer is
    given their dimension names (``extra_names``).
    """

    actions: np.ndarray
    states: np.ndarray | None = None
    task: str | None = None
    extra: dict[str, np.ndarray] | None = None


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


def _iter_checked(factory: RecordFactory, d: int, s: int | None, source: str,
                  extra_dims: dict[str, int] | None = None) -> Iterator[tuple[np.ndarray, np.ndarray | None, str, dict[str, np.ndarray]]]:
    """(actions float32 (T, d), states float32 (T, s) or None, task text, extra features float32 (T, k) by
    name) per record, shapes checked."""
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
        extras: dict[str, np.ndarray] = {}
        for key, k in (extra_dims or {}).items():
            x = np.asarray((getattr(rec, "extra", None) or {}).get(key, np.zeros((0, 0))))
            if x.shape != (a.shape[0], k):
                raise InputError(f"episode {i} of {source} has {key} shape {x.shape}, expected ({a.shape[0]}, {k})")
            extras[key] = x.astype(np.float32)
        yield a.astype(np.float32), st, str(rec.task) if rec.task else DEFAULT_TASK, extras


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
    extras: dict[str, np.ndarray] | None = None,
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
            **{k: _list_array(x, list_type) for k, x in (extras or {}).items()},
            "timestamp": pa.array((frames / fps).astype(np.float32)),
            "frame_index": pa.array(frames),
            "episode_index": pa.array(np.full(t, episode_index, dtype=np.int64)),
            "index": pa.array(start + frames),
            "task_index": pa.array(np.full(t, task_index, dtype=np.int64)),
        }
    )
    return pa.table(columns)


def _features(d: int, names: list[str], state_names: Sequence[str] | None = None,
              extra_names: dict[str, list[str]] | None = None) -> dict[str, Any]:
    scalar = {"shape": [1], "names": None}
    out: dict[str, Any] = {}
    if state_names is not None:
        out[STATE_KEY] = {"dtype": "float32", "shape": [len(state_names)], "names": list(state_names)}
    out.update(
        {
            "action": {"dtype": "float32", "shape": [d], "names": list(names)},
            **{k: {"dtype": "float32", "shape": [len(n)], "names": list(n)} for k, n in (extra_names or {}).items()},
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
        is_list = f.get("names") is not None  # the vector features (state, action, extras); scalars have names None
        hf[key] = {"feature": value, "length": int(f["shape"][0]), "_type": "List"} if is_list else value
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


def _episode_records(episodes: Episodes, task: str | None) -> tuple[RecordFactory, tuple[str, ...] | None]:
    """(a factory of FrameRecords of ``episodes``, the state names or None): states when the source has them."""
    state_names = getattr(episodes, "state_dim_names", None)
    if state_names is not None and hasattr(episodes, "iter_records"):

        def factory() -> Iterator[FrameRecord]:
            for rec in episodes.iter_records():
                yield FrameRecord(rec.actions, rec.states, task if task is not None else rec.task)

        return factory, tuple(state_names)

    def plain() -> Iterator[FrameRecord]:
        for a, text in zip(episodes, _episode_tasks(episodes, task)):
            yield FrameRecord(np.asarray(a), None, text)

    return plain, None


def planned_episodes(episodes: Episodes, task: str | None) -> tuple[list[int], list[str]] | None:
    """(steps, task text) of each episode from what the reader already knows (``Episodes.episode_lengths``,
    ``Episodes.tasks``), so ``convert --workers`` plans its files without reading the rows; None when unknown."""
    lengths = episodes.episode_lengths
    if lengths is None and episodes.n_episodes == 1 and episodes.n_steps is not None:
        lengths = (int(episodes.n_steps),)  # one episode (a .npy): its steps are the source's
    if lengths is None:
        return None
    return [int(n) for n in lengths], [text for _, text in zip(lengths, _episode_tasks(episodes, task))]


def write_lerobot(
    episodes: Episodes,
    out: str | Path,
    *,
    task: str | None = None,
    robot_type: str | None = None,
    on_episode: ProgressCallback | None = None,
    in_memory_limit: int = 8_000_000,
    data_file_mb: float = DEFAULT_DATA_FILE_MB,
    chunks_size: int = DEFAULT_CHUNKS_SIZE,
    runner: Any = None,
    source_ref: Any = None,
) -> WriteResult:
    """Write ``episodes`` as a LeRobot v3.0 dataset directory at ``out`` (atomically).

    ``task``: one task text for every episode (default: the source's
    per-episode tasks, else ``"unspecified task"``). States are written as
    ``observation.state`` when the source carries them (``iter_records()``
    with ``state_dim_names``). Needs ``episodes.fps`` (InputError otherwise:
    pass --fps). ``data_file_mb`` (MiB) and ``chunks_size``: the file layout
    (:mod:`fasttok.writers.lerobot_files`). ``runner`` (a
    :class:`fasttok.parallel.Runner` with more than one worker) and
    ``source_ref`` (the :class:`fasttok.parallel.tasks.SourceRef` that
    reopens ``episodes`` in a worker): the data files are written by the
    workers, a contiguous run of whole files each; the output is the same
    bytes as with one process (:mod:`fasttok.writers.lerobot_parallel`).
    """
    fps = _require_fps(episodes)
    factory, state_names = _episode_records(episodes, task)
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
        data_file_mb=data_file_mb,
        chunks_size=chunks_size,
        runner=runner,
        shard_source=None if source_ref is None else (source_ref, task),
        plan=planned_episodes(episodes, task),
    )


def frame_schema(d: int, s: int | None, hf_meta: bytes, extra_dims: dict[str, int] | None = None) -> Any:
    """The data files' Arrow schema (with the ``huggingface`` metadata)."""
    empty = _frame_table(np.zeros((0, d), np.float32), 0, 0, 0, 1.0, "fixed_size_list",
                         None if s is None else np.zeros((0, s), np.float32),
                         {k: np.zeros((0, n), np.float32) for k, n in (extra_dims or {}).items()})
    return empty.schema.with_metadata({b"huggingface": hf_meta})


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
    data_file_mb: float = DEFAULT_DATA_FILE_MB,
    chunks_size: int = DEFAULT_CHUNKS_SIZE,
    runner: Any = None,
    shard_source: tuple[Any, str | None] | None = None,
    plan: tuple[list[int], list[str]] | None = None,
    extra_names: dict[str, list[str]] | None = None,
) -> WriteResult:
    """Write episode records (actions, optional states, task text) as a LeRobot v3.0 dataset at ``out``.

    ``records()`` returns a fresh iterable each call (iterated once; twice
    with ``runner``: a first pass reads the lengths and tasks to plan the
    files, unless ``plan`` gives each episode's steps and task text, as
    :func:`planned_episodes` does). ``fps`` in Hz; ``state_names`` (one per state dimension) turns
    on the ``observation.state`` feature. ``extra_info`` is merged into
    ``meta/info.json["fasttok"]`` (e.g. how a recording was made).
    ``extra_names``: more float features of every record's ``extra`` (name →
    dimension names), written after ``action`` with their own statistics
    (one process only: not with ``runner``).
    ``data_file_mb``/``chunks_size``: the layout
    (:mod:`fasttok.writers.lerobot_files`). ``runner`` and ``shard_source``
    ((SourceRef, task) that reopen the records in a worker): see
    :func:`write_lerobot`. The statistics are exact whatever the workers
    (:mod:`fasttok.writers.lerobot_stats`). Atomic.
    """
    from fasttok.writers.lerobot_files import Layout, ShardStart, ShardWriter, write_episodes_meta
    from fasttok.writers.lerobot_stats import GlobalStats, file_values

    if not fps or fps <= 0:
        raise InputError(f"a LeRobot dataset needs a positive fps, got {fps}")
    d = len(action_names)
    s = None if state_names is None else len(state_names)
    extra_dims = {k: len(n) for k, n in (extra_names or {}).items()}
    layout = Layout.of(d + sum(extra_dims.values()), s, data_file_mb, chunks_size)
    features = _features(d, list(action_names), state_names, extra_names)
    hf_meta = _huggingface_metadata(features)
    schema = frame_schema(d, s, hf_meta, extra_dims)
    keys = (["action"] if s is None else [STATE_KEY, "action"]) + list(extra_dims)
    parallel = runner is not None and shard_source is not None and runner.engine.workers > 1
    if parallel and extra_dims:
        raise InputError("extra features are written by one process only", hint="use one worker")
    out = Path(out)
    with atomic_directory(out, LEROBOT_DIR) as tmp:
        if parallel:
            from fasttok.writers.lerobot_parallel import write_shards

            assert shard_source is not None
            results, task_ids = write_shards(records, tmp, layout, fps, d, s, source, schema, hf_meta, runner,
                                             shard_source, on_episode, plan)
        else:
            task_ids: dict[str, int] = {}  # type: ignore[no-redef]
            writer = ShardWriter(tmp, layout, ShardStart(), fps, schema, hf_meta, keys)
            try:
                for a32, s32, text, extras in _iter_checked(records, d, s, source, extra_dims):
                    if a32.shape[0] == 0:
                        continue
                    writer.add(a32, s32, task_ids.setdefault(text, len(task_ids)), text, extras)
                    if on_episode is not None:
                        on_episode(writer.result.n_episodes)
            finally:
                results = [writer.close()]
        n_episodes = sum(r.n_episodes for r in results)
        total = sum(r.n_frames for r in results)
        if not n_episodes:
            raise InputError(f"{source}: no non-empty episodes to write")
        write_episodes_meta(tmp, [t for r in results for t in r.meta], layout)
        _write_tasks_parquet(tmp / "meta" / "tasks.parquet", task_ids)
        files = [Path(f) for r in results for f in r.files]
        stats_json: dict[str, Any] = {}
        dropped = 0
        for key in keys:
            acc = GlobalStats(s if key == STATE_KEY else extra_dims.get(key, d), in_memory_limit)  # type: ignore[arg-type]
            for r in results:
                for block in r.moments[key]:
                    acc.add_block(block, 0)
                acc.dropped_rows += r.dropped[key]
            run_pass = None if not parallel else _file_pass_runner(files, key, runner)
            stats_json[key] = acc.result(partial(file_values, files, key), source, run_pass=run_pass)
            if key == "action":
                dropped = acc.dropped_rows
        write_json_atomic(tmp / "meta" / "stats.json", stats_json)
        block = _fasttok_block(source, source_format, fps_source, dropped)
        block.update(extra_info or {})
        info = {
            "codebase_version": "v3.0",
            "robot_type": robot_type,
            "total_episodes": n_episodes,
            "total_frames": total,
            "total_tasks": len(task_ids),
            "chunks_size": int(chunks_size),
            "data_files_size_in_mb": int(data_file_mb) if float(data_file_mb).is_integer() else data_file_mb,
            "video_files_size_in_mb": 200,
            "fps": fps,
            "splits": {"train": f"0:{n_episodes}"},
            "data_path": V3_DATA_PATH,
            "video_path": None,
            "features": features,
            "fasttok": block,
        }
        write_json_atomic(tmp / "meta" / "info.json", info)
    notes = ["actions stored as float32", "meta/stats.json: exact global statistics",
             f"{len(files)} data file(s) of at most {data_file_mb:g} MB"]
    if s is not None:
        notes[0] = "actions and states stored as float32"
    if dropped:
        notes.append(f"{dropped} row(s) with NaN/inf kept in data, left out of stats")
    return WriteResult(str(out), "lerobot-v3.0", n_episodes, total, d, fps, list(action_names), notes)


def _file_pass_runner(files: Sequence[Path], key: str, runner: Any) -> Callable:
    """A streamed-quantile pass runner: one task per data file on ``runner``, merged exactly."""
    from fasttok.normalize import merge_pass_results
    from fasttok.writers.lerobot_stats import file_quantile_pass

    def run_pass(gather: list, refine: list, bins: int):
        tasks = [(file_quantile_pass, ([str(f)], key, gather, refine, bins)) for f in files]
        return merge_pass_results(runner.imap(tasks))

    return run_pass
