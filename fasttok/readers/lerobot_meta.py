"""The meta of a local LeRobot dataset (v3.0, v2.x): its layout, features, tasks and stats (no data rows).

Read by :mod:`fasttok.readers.lerobot` (the reader) and
:mod:`fasttok.readers.lerobot_shards` (shards that open only their files):

- :func:`read_layout`: the codebase version and :class:`Layout` (data files in
  episode order, per-episode lengths and tasks, and which file holds each
  episode) from ``meta/episodes/*.parquet`` (v3.0) or ``meta/episodes.jsonl`` (v2.x).
- :func:`feature_names`, :func:`_float_features`, :func:`_feature_dim`: the
  ``meta/info.json`` features.
- :func:`_task_table`, :func:`_first_task_indices`: task texts by ``task_index``.
- :func:`_dataset_stats`: ``meta/stats.json`` (or v2.1's per-episode stats,
  aggregated) for the selected keys and dimensions.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import numpy as np

from fasttok.errors import SourceError
from fasttok.readers.arraytools import natural_key
from fasttok.readers.parquet import iter_parquet_runs, parquet_errors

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

