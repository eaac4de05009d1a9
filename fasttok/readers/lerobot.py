"""Reader for local LeRobot dataset directories (codebase v3.0 and v2.x), pyarrow only.

A directory with ``meta/info.json`` is a LeRobot dataset. ``fps`` (Hz) comes
from ``meta/info.json``; actions are the ``ReadOptions.keys`` features
(default ``action``; several are concatenated in the order given), then
``ReadOptions.dims`` selects dimensions. Each episode is a (T_i, d) float64
array of T_i control steps (rows), in the dataset's units (LeRobot stores
float32; the values are widened exactly).

Layouts read
------------
v3.0
    ``data/chunk-XXX/file-XXX.parquet`` with many episodes per file (file
    list from ``meta/episodes/chunk-*/file-*.parquet``: per episode
    ``data/chunk_index``, ``data/file_index``, ``length``, ``tasks``; the
    ``data_path`` template of info.json), ``meta/stats.json``,
    ``meta/tasks.parquet``.
v2.1 / v2.0
    one parquet per episode at ``data_path`` (default
    ``data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet``,
    ``episode_chunk = episode_index // chunks_size``), ``meta/episodes.jsonl``
    (episode_index, tasks, length), ``meta/tasks.jsonl``; stats in
    ``meta/stats.json`` (v2.0) or per episode in ``meta/episodes_stats.jsonl``
    (v2.1; aggregated here: min, max, count-weighted mean, pooled std, no
    quantiles).

States and tasks
    ``ReadOptions.state_key`` (default ``observation.state`` when the
    dataset declares it as a float feature) is the per-step state;
    :meth:`Episodes.iter_records` yields it with the actions. An episode's
    task is its ``tasks`` entry in the episodes meta; where the meta lacks
    it, the ``task_index`` column mapped through ``meta/tasks.parquet``
    (v3.0) or ``meta/tasks.jsonl`` (v2.x). ``Episodes.tasks``,
    ``Episodes.state_dim_names`` and ``Episodes.episode_ids`` are set.

Episode boundaries are the contiguous runs of the ``episode_index`` column;
episodes are yielded in the order of the files (episode order).

Streaming: opening reads the selected columns once, one row group at a time,
to validate the dimension, count rows per episode and count NaN/inf;
iterating re-reads them the same way. Memory: one row group plus one episode.

Typed fields: ``Episodes.episode_ids`` (dataset episode_index per yielded
episode, also ``episode_labels``), ``tasks`` (task text per episode, several
joined with "; "), ``source_stats`` (the selected feature's entry of the
dataset stats, concatenated over keys and restricted to ``dims``; usable with
``NormStats.from_lerobot_stats``, and where it came from),
``counts.nonfinite_values``. ``Episodes.metadata`` (report facts):
``codebase_version``, ``keys``, ``robot_type``, ``state_key``.
Note that LeRobot's q01/q99 aggregate per-episode quantiles; they are not the
exact global quantiles fasttok computes.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterator, NamedTuple, Sequence

import numpy as np

from fasttok.episodes import EpisodeRecord, Episodes
from fasttok.errors import SourceError
from fasttok.readers import ReaderSpec, ReadOptions
from fasttok.readers.arraytools import natural_key, select_dims
from fasttok.readers.finite import NonFinite
from fasttok.readers.parquet import iter_parquet_runs, parquet_errors
from fasttok.sourceinfo import SourceStats

FLOAT_DTYPES = {"float16", "float32", "float64", "bfloat16"}
V3_DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V2_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
STAT_KEYS_PER_DIM = ("min", "max", "mean", "std", "q01", "q10", "q50", "q90", "q99")


class ShardMismatch(SourceError):
    """A shard's files do not hold what the meta says (the caller opens the whole dataset instead)."""


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SourceError(f"cannot read {path}: {exc}", hint="the dataset's meta/ folder looks damaged") from None


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    rows = []
    n = 0  # lines read so far; the error names the line (0: the file could not be opened)
    try:
        with open(path) as fh:
            for line in fh:
                n += 1
                line = line.strip()
                if line:
                    rows.append(json.loads(line))
    except (OSError, json.JSONDecodeError) as exc:
        raise SourceError(f"cannot read {path} (line {n}): {exc}", hint="the dataset's meta/ folder looks damaged") from None
    return rows


def feature_names(key: str, feature: dict[str, Any], d: int) -> list[str]:
    """Dimension names of one feature: ``names`` as a list, ``{"motors": [...]}``, nested lists; else ``key[i]``."""

    def flatten(obj: Any) -> list[str] | None:
        if obj is None:
            return None
        if isinstance(obj, str):
            return [obj]
        if isinstance(obj, dict):
            out: list[str] = []
            for v in obj.values():
                got = flatten(v)
                if got is None:
                    return None
                out.extend(got)
            return out
        if isinstance(obj, (list, tuple)):
            out = []
            for v in obj:
                got = flatten(v)
                if got is None:
                    return None
                out.extend(got)
            return out
        return [str(obj)]

    names = flatten(feature.get("names"))
    if names is not None and len(names) == d:
        return names
    return [f"{key}[{i}]" for i in range(d)]


def _feature_dim(feature: dict[str, Any]) -> int:
    shape = feature.get("shape") or [1]
    return int(np.prod([int(s) for s in shape]))


def _float_features(features: dict[str, Any]) -> list[str]:
    return [k for k, f in features.items() if isinstance(f, dict) and f.get("dtype") in FLOAT_DTYPES]


def _task_text(tasks: Any) -> str:
    if tasks is None:
        return ""
    if isinstance(tasks, str):
        return tasks
    return "; ".join(str(t) for t in tasks)


class Layout(NamedTuple):
    """Where a dataset's episodes are: ``files`` (data files in episode order), ``lengths`` and ``tasks``
    ({episode_index: ...} from the meta), and, when the meta lists the episodes, ``meta_ids`` (episode
    indices in order) and ``meta_file`` (the position in ``files`` of each one's data file)."""

    files: list[Path]
    lengths: dict[int, int]
    tasks: dict[int, str]
    meta_ids: list[int] | None = None
    meta_file: list[int] | None = None


def _v3_layout(root: Path, info: dict[str, Any]) -> Layout:
    """The layout from ``meta/episodes/*/*.parquet`` (columns read as arrays; the task lists as Python)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    template = info.get("data_path") or V3_DATA_PATH
    meta_files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"), key=lambda p: natural_key(str(p)))
    lengths: dict[int, int] = {}
    tasks: dict[int, str] = {}
    files: list[Path] = []
    if meta_files:
        wanted = ["episode_index", "length", "tasks", "data/chunk_index", "data/file_index"]
        parts = []
        for mf in meta_files:
            with parquet_errors(mf):
                names = pq.read_schema(mf).names
                parts.append(pq.read_table(mf, columns=[c for c in wanted if c in names]))
        with parquet_errors(meta_files[0]):
            table = pa.concat_tables(parts, promote_options="default")
        names = table.schema.names
        ids = np.asarray(table.column("episode_index").to_numpy(zero_copy_only=False), dtype=np.int64)
        order = np.argsort(ids, kind="stable")
        ids = ids[order]
        if "length" in names and table.column("length").null_count == 0:
            lengths = dict(zip(ids.tolist(), np.asarray(table.column("length").to_numpy(zero_copy_only=False))[order].tolist()))
        if "tasks" in names:
            texts = table.column("tasks").to_pylist()
            tasks = {int(e): _task_text(texts[i]) for e, i in zip(ids, order) if texts[i] is not None}
        if "data/chunk_index" in names and "data/file_index" in names:
            chunk = np.asarray(table.column("data/chunk_index").to_numpy(zero_copy_only=False), dtype=np.int64)[order]
            file = np.asarray(table.column("data/file_index").to_numpy(zero_copy_only=False), dtype=np.int64)[order]
            where: dict[tuple[int, int], int] = {}
            meta_file = []
            for cf in zip(chunk.tolist(), file.tolist()):
                if cf not in where:
                    where[cf] = len(files)
                    files.append(root / template.format(chunk_index=cf[0], file_index=cf[1]))
                meta_file.append(where[cf])
            return Layout(files, lengths, tasks, ids.tolist(), meta_file)
    if not files:
        files = sorted((root / "data").glob("**/*.parquet"), key=lambda p: natural_key(str(p.relative_to(root))))
    return Layout(files, lengths, tasks)


def _v2_layout(root: Path, info: dict[str, Any]) -> Layout:
    template = info.get("data_path") or V2_DATA_PATH
    chunks_size = int(info.get("chunks_size") or 1000)
    lengths: dict[int, int] = {}
    tasks: dict[int, str] = {}
    ep_file = root / "meta" / "episodes.jsonl"
    if ep_file.is_file():
        rows = sorted(_read_jsonl(ep_file), key=lambda r: int(r["episode_index"]))
        files = []
        for r in rows:
            ep = int(r["episode_index"])
            if r.get("length") is not None:
                lengths[ep] = int(r["length"])
            tasks[ep] = _task_text(r.get("tasks"))
            files.append(root / template.format(episode_chunk=ep // chunks_size, episode_index=ep, chunk_index=ep // chunks_size))
        ids = [int(r["episode_index"]) for r in rows]
        return Layout(files, lengths, tasks, ids, list(range(len(ids))))
    files = sorted((root / "data").glob("**/*.parquet"), key=lambda p: natural_key(str(p.relative_to(root))))
    return Layout(files, lengths, tasks)


def read_layout(root: Path, info: dict[str, Any]) -> tuple[str, Layout]:
    """(codebase_version, layout) of the dataset at ``root`` with this ``info.json``; SourceError for other versions."""
    version = str(info.get("codebase_version", ""))
    if version.startswith("v3"):
        return version, _v3_layout(root, info)
    if version.startswith("v2"):
        return version, _v2_layout(root, info)
    raise SourceError(
        f"{root}: LeRobot codebase_version {version or '(missing)'} is not supported",
        hint="fasttok reads v2.0, v2.1 and v3.0; convert older datasets with LeRobot's scripts",
    )


def _task_table(root: Path, version: str) -> dict[int, str]:
    """{task_index: text} from meta/tasks.parquet (v3.0) or meta/tasks.jsonl (v2.x); {} when absent."""
    out: dict[int, str] = {}
    pq_path, jl_path = root / "meta" / "tasks.parquet", root / "meta" / "tasks.jsonl"
    if version.startswith("v3") and pq_path.is_file():
        import pyarrow.parquet as pq

        table = pq.read_table(pq_path)
        names = table.schema.names
        if "task_index" in names and "task" in names:
            for r in table.select(["task_index", "task"]).to_pylist():
                out[int(r["task_index"])] = str(r["task"])
    elif jl_path.is_file():
        for r in _read_jsonl(jl_path):
            if "task_index" in r and "task" in r:
                out[int(r["task_index"])] = str(r["task"])
    return out


def _first_task_indices(files: Sequence[Path]) -> dict[int, list[int]]:
    """{episode_index: its distinct task_index values, in order} from the data files (two int columns read)."""
    out: dict[int, list[int]] = {}
    for label, a in iter_parquet_runs(files, ["task_index"], split_column="episode_index", file_is_episode=False):
        got = out.setdefault(int(label), [])
        for t in dict.fromkeys(int(x) for x in a[:, 0]):
            if t not in got:
                got.append(t)
    return out


def _aggregate_episode_stats(rows: list[dict[str, Any]], key: str) -> dict[str, Any] | None:
    """min/max/mean/std/count of one feature from v2.1 ``episodes_stats.jsonl`` rows (no quantiles)."""
    per = [r.get("stats", {}).get(key) for r in rows]
    per = [s for s in per if s and all(k in s for k in ("min", "max", "mean", "std", "count"))]
    if not per:
        return None
    n = np.array([float(np.asarray(s["count"]).reshape(-1)[0]) for s in per])
    mins = np.array([np.asarray(s["min"], dtype=np.float64).reshape(-1) for s in per])
    maxs = np.array([np.asarray(s["max"], dtype=np.float64).reshape(-1) for s in per])
    means = np.array([np.asarray(s["mean"], dtype=np.float64).reshape(-1) for s in per])
    stds = np.array([np.asarray(s["std"], dtype=np.float64).reshape(-1) for s in per])
    total = n.sum()
    mean = (n[:, None] * means).sum(axis=0) / total
    var = (n[:, None] * (stds**2 + (means - mean) ** 2)).sum(axis=0) / total
    return {
        "min": mins.min(axis=0).tolist(),
        "max": maxs.max(axis=0).tolist(),
        "mean": mean.tolist(),
        "std": np.sqrt(var).tolist(),
        "count": [int(total)],
    }


def _dataset_stats(root: Path, keys: Sequence[str], dims: np.ndarray | None) -> tuple[dict[str, Any] | None, str | None]:
    """The stats entry for ``keys`` (concatenated per dimension, restricted to ``dims``) and where it came from."""
    stats_path = root / "meta" / "stats.json"
    per_key: list[dict[str, Any]] = []
    source = None
    if stats_path.is_file():
        stats = _read_json(stats_path)
        if all(k in stats for k in keys):
            per_key = [stats[k] for k in keys]
            source = "meta/stats.json (LeRobot; quantiles aggregated from per-episode quantiles)"
    if not per_key:
        ep_stats = root / "meta" / "episodes_stats.jsonl"
        if ep_stats.is_file():
            rows = _read_jsonl(ep_stats)
            got = [_aggregate_episode_stats(rows, k) for k in keys]
            if all(g is not None for g in got):
                per_key = got  # type: ignore[assignment]
                source = "meta/episodes_stats.jsonl (aggregated by fasttok; no quantiles)"
    if not per_key:
        return None, None
    out: dict[str, Any] = {}
    for stat in STAT_KEYS_PER_DIM:
        if all(stat in s for s in per_key):
            vec = np.concatenate([np.asarray(s[stat], dtype=np.float64).reshape(-1) for s in per_key])
            out[stat] = (vec if dims is None else vec[dims]).tolist()
    if "count" in per_key[0]:
        out["count"] = [int(np.asarray(per_key[0]["count"]).reshape(-1)[0])]
    return out, source


def open_lerobot(path: Path, options: ReadOptions) -> Episodes:
    """Open a local LeRobot dataset directory (v3.0 or v2.x) as :class:`Episodes`."""
    root = Path(path)
    info = _read_json(root / "meta" / "info.json")
    version, layout = read_layout(root, info)
    return open_layout(root, options, info, version, layout)


def open_layout(root: Path, options: ReadOptions, info: dict[str, Any], version: str, layout: Layout,
                expect_ids: Sequence[int] | None = None) -> Episodes:
    """The dataset's episodes in ``layout.files`` (all of them, or a shard's files: see
    :mod:`fasttok.readers.lerobot_shards`). ``expect_ids``: the episode indices those files must hold, in
    order (a :class:`ShardMismatch` otherwise, raised after the validation pass)."""
    import pyarrow.parquet as pq

    files, meta_lengths, tasks = layout.files, layout.lengths, layout.tasks
    features = info.get("features") or {}
    floats = _float_features(features)
    keys = tuple(options.keys) if options.keys else ("action",)
    unknown = [k for k in keys if k not in floats]
    if unknown:
        what = "not a float feature" if all(k in features for k in unknown) else "not a feature"
        raise SourceError(
            f"{root}: --key {', '.join(unknown)} is {what} of this dataset",
            hint=f"float features: {', '.join(floats) or '(none)'}",
        )
    total_episodes = info.get("total_episodes")
    if not files or total_episodes == 0 or info.get("total_frames") == 0:
        raise SourceError(f"{root} holds no steps (empty dataset: meta/info.json lists no episodes or frames)",
                          hint="record or download some episodes first")
    missing = [f for f in files if not f.is_file()]
    if missing:
        raise SourceError(
            f"{root}: {len(missing)} of {len(files)} data file(s) missing, e.g. {missing[0].relative_to(root)}",
            hint="download the dataset's data/ folder too, or check the path",
        )

    widths = [_feature_dim(features[k]) for k in keys]
    names: list[str] = []
    for k, w in zip(keys, widths):
        names.extend(feature_names(k, features[k], w))
    if len(keys) > 1 and len(set(names)) != len(names):
        names = [f"{k}.{n}" for k, w in zip(keys, widths) for n in feature_names(k, features[k], w)]
    d_declared = int(sum(widths))
    idx, sel_names = select_dims(options.dims, d_declared, names, f"--key {','.join(keys)}")

    state_key = options.state_key
    if state_key is not None and state_key not in floats:
        raise SourceError(
            f"{root}: --state-key {state_key} is not a float feature of this dataset",
            hint=f"float features: {', '.join(floats) or '(none)'}",
        )
    if state_key is None and "observation.state" in floats and "observation.state" not in keys:
        state_key = "observation.state"
    if state_key in keys:
        raise SourceError(f"{root}: --state-key {state_key} is also an action --key", hint="choose different features")
    state_w = _feature_dim(features[state_key]) if state_key else 0
    state_names = tuple(feature_names(state_key, features[state_key], state_w)) if state_key else None

    # columns present?
    with parquet_errors(files[0]):
        schema_names = pq.read_schema(files[0]).names
    absent = [k for k in (*keys, "episode_index", *((state_key,) if state_key else ())) if k not in schema_names]
    if absent:
        raise SourceError(
            f"{files[0]} lacks column(s) {absent} declared in meta/info.json",
            hint="the dataset's data and meta disagree; re-download it",
        )

    where = str(root)

    def raw_runs() -> Iterator[tuple[int, np.ndarray]]:
        for label, a in iter_parquet_runs(files, keys, split_column="episode_index", file_is_episode=False):
            if a.shape[1] != d_declared:
                raise SourceError(
                    f"{where}: episode {label} has dimension {a.shape[1]}, meta/info.json declares {d_declared} "
                    f"for {','.join(keys)}",
                    hint="the dataset has varying dimension; fix its data or its info.json",
                )
            yield int(label), a

    # validation pass
    episode_ids: list[int] = []
    lengths: list[int] = []
    nonfinite = NonFinite(where, options.strict)
    for label, a in raw_runs():
        episode_ids.append(label)
        lengths.append(a.shape[0])
        nonfinite.check(a if idx is None else a[:, idx], label)
    if expect_ids is not None and list(expect_ids) != episode_ids:
        raise ShardMismatch(f"{root}: the data files do not hold the episodes their meta lists")
    if not episode_ids or sum(lengths) == 0:
        raise SourceError(f"{root} holds no steps (empty dataset: no episodes with rows in its data files)",
                          hint="record or download some episodes first")

    warnings: list[str] = []
    if len(set(episode_ids)) != len(episode_ids):
        warnings.append(f"{root}: some episode_index values appear in several separate runs; each run is read as one episode")
    mism = [(e, meta_lengths[e], n) for e, n in zip(episode_ids, lengths) if e in meta_lengths and meta_lengths[e] != n]
    if mism:
        e, m, n = mism[0]
        warnings.append(f"{len(mism)} episode(s) differ in length from the meta (episode {e}: meta {m}, data {n}); using the data")

    stats, stats_source = _dataset_stats(root, keys, idx)

    def factory() -> Iterator[np.ndarray]:
        for _label, a in raw_runs():
            yield a if idx is None else a[:, idx]

    # tasks: the episodes meta first, else task_index -> tasks table
    table = _task_table(root, version)
    episode_tasks = {e: tasks[e] for e in episode_ids if tasks.get(e)}
    if len(episode_tasks) < len(set(episode_ids)) and table and "task_index" in schema_names:
        for e, t_idx in _first_task_indices(files).items():
            if e not in episode_tasks and any(t in table for t in t_idx):
                episode_tasks[e] = "; ".join(table[t] for t in t_idx if t in table)
    task_tuple = tuple(episode_tasks.get(e, "") for e in episode_ids) if episode_tasks else None

    def records() -> Iterator[EpisodeRecord]:
        cols = (*keys, state_key) if state_key else keys
        for n, (label, a) in enumerate(iter_parquet_runs(files, cols, split_column="episode_index", file_is_episode=False)):
            if a.shape[1] != d_declared + state_w:
                raise SourceError(
                    f"{where}: episode {label} has {a.shape[1]} values per row, meta/info.json declares "
                    f"{d_declared + state_w} for {','.join(cols)}",
                    hint="the dataset has varying dimension; fix its data or its info.json",
                )
            act = a[:, :d_declared]
            yield EpisodeRecord(
                actions=act if idx is None else act[:, idx],
                states=a[:, d_declared:] if state_key else None,
                task=None if task_tuple is None else task_tuple[n],
                episode_id=int(label),
            )

    fps = info.get("fps")
    metadata: dict[str, Any] = {
        "codebase_version": version,
        "keys": list(keys),
        "robot_type": info.get("robot_type"),
    }
    if state_key:
        metadata["state_key"] = state_key
    ep = Episodes(
        source=str(root),
        fps=float(fps) if fps else None,
        dim_names=sel_names,
        iter_factory=factory,
        fps_source="meta/info.json" if fps else "unknown",
        n_episodes=len(episode_ids),
        n_steps=int(sum(lengths)),
        format=f"lerobot-{version}",
        metadata=metadata,
        warnings=warnings,
        tasks=task_tuple,
        state_dim_names=state_names,
        episode_ids=tuple(episode_ids),
        episode_labels=tuple(episode_ids),
        record_factory=records,
        source_stats=None if stats is None else SourceStats(stats, stats_source or "meta/stats.json"),
    )
    return nonfinite.finish(ep)


def _sniff(p: Path) -> bool:
    return p.is_dir() and (p / "meta" / "info.json").is_file()


def _open_subset(path: Path, options: ReadOptions, positions: Sequence[int]) -> Episodes:
    """The episodes at ``positions``: only their data files where the meta is trusted, else all, then the subset."""
    from fasttok.readers.lerobot_shards import open_positions

    got = open_positions(path, options, positions)
    return got if got is not None else open_lerobot(path, options).subset(list(positions), "shard")


def _file_shards(path: Path, options: ReadOptions, n_episodes: int) -> list[list[int]] | None:
    from fasttok.readers.lerobot_shards import file_shards

    return file_shards(path, options, n_episodes)


SPEC = ReaderSpec("lerobot", _sniff, open_lerobot, "LeRobot dataset directory (v3.0, v2.1)",
                  open_subset=_open_subset, natural_shards=_file_shards)
