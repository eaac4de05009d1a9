"""LeRobot v3.0's file layout: data files split at a size, files grouped in chunks, the meta/episodes files.

A data file holds whole episodes (an episode is never split across files).
The next episode starts a new file when the file's frames would reach
``data_files_size_in_mb`` (MiB, as LeRobot counts: 1024² bytes) at the
dataset's *frame size*: the bytes one frame takes in Arrow's memory layout
(4 per float32 value of ``action`` and ``observation.state``, 4 for
``timestamp``, 8 for each of the four int64 index columns). The rule uses
only the episode lengths, so the files are the same however many processes
write them; on disk a file is somewhat smaller (snappy compression, as
LeRobot writes; dictionary encoding only for ``episode_index`` and
``task_index``, where values repeat). Files are numbered ``file-000``, ``file-001``, … inside
``chunk-000`` until ``chunks_size`` files, then ``chunk-001`` (LeRobot's
``update_chunk_file_indices``). Row groups hold whole episodes, about
:data:`ROW_GROUP_ROWS` rows each (LeRobot writes one per episode, which costs
readers a seek per episode at DROID's 95k episodes).

The meta/episodes rows follow the same size rule on their own estimated
size, in ``meta/episodes/chunk-XXX/file-XXX.parquet``.

:class:`ShardWriter` writes the data files of a run of consecutive episodes
(the whole dataset, or one ``--workers`` task's share starting on a file
boundary) and returns what the caller merges: per episode its metadata row
(an Arrow table), its block moments per feature for the global statistics,
and the rows left out of them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

DEFAULT_DATA_FILE_MB = 100
"""LeRobot's default ``data_files_size_in_mb``."""
DEFAULT_CHUNKS_SIZE = 1000
"""LeRobot's default ``chunks_size`` (files per chunk directory)."""
ROW_GROUP_ROWS = 1 << 17
"""Rows after which a data file's buffered episodes are written as one row group (whole episodes)."""
META_BATCH = 4096
"""Episodes per row group of a meta/episodes file."""
V3_DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V3_EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INDEX_FRAME_BYTES = 4 + 4 * 8
"""timestamp (float32) and frame_index, episode_index, index, task_index (int64), per frame."""


def next_file(chunk: int, file: int, chunks_size: int) -> tuple[int, int]:
    """The (chunk, file) indices after this one (a new chunk directory every ``chunks_size`` files)."""
    return (chunk + 1, 0) if file >= chunks_size - 1 else (chunk, file + 1)


@dataclass(frozen=True)
class Layout:
    """The size rule: ``limit_bytes`` per data file, ``chunks_size`` files per chunk, ``frame_bytes`` per frame."""

    limit_bytes: int
    chunks_size: int
    frame_bytes: int

    @classmethod
    def of(cls, d: int, s: int | None, data_file_mb: float = DEFAULT_DATA_FILE_MB,
           chunks_size: int = DEFAULT_CHUNKS_SIZE) -> Layout:
        from fasttok.errors import InputError

        if not data_file_mb > 0:
            raise InputError(f"--data-file-size-mb must be > 0, got {data_file_mb}", hint="e.g. 100 (LeRobot's default)")
        if chunks_size < 1:
            raise InputError(f"chunks_size must be ≥ 1, got {chunks_size}")
        return cls(int(data_file_mb * 1024 * 1024), int(chunks_size), 4 * d + 4 * (s or 0) + INDEX_FRAME_BYTES)

    def starts_new_file(self, rows_in_file: int, t: int) -> bool:
        """True when an episode of ``t`` frames must open a new file after ``rows_in_file`` frames."""
        return rows_in_file > 0 and (rows_in_file + t) * self.frame_bytes >= self.limit_bytes

    def file_starts(self, lengths: Sequence[int]) -> list[int]:
        """Positions (in ``lengths``, empty episodes included) of the episodes that open a data file."""
        starts: list[int] = []
        rows = 0
        for pos, t in enumerate(lengths):
            if t == 0:
                continue
            if not starts or self.starts_new_file(rows, t):
                starts.append(pos)
                rows = 0
            rows += t
        return starts


@dataclass
class ShardStart:
    """Where a shard begins: its first episode index, global frame index and (chunk, file) indices."""

    episode_index: int = 0
    frame_index: int = 0
    chunk: int = 0
    file: int = 0


@dataclass
class ShardResult:
    """What :class:`ShardWriter` wrote: per non-empty episode its meta row (``meta``, a pyarrow Table, no
    meta/episodes/* columns), block moments per feature and rows left out of the statistics."""

    meta: list[Any] = field(default_factory=list)
    moments: dict[str, list] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    n_episodes: int = 0
    n_frames: int = 0
    files: list[str] = field(default_factory=list)


class ShardWriter:
    """Writes consecutive episodes into the data files under ``root`` from ``start`` (see the module doc)."""

    def __init__(self, root: Path, layout: Layout, start: ShardStart, fps: float, schema: Any,
                 hf_meta: bytes, feature_keys: Sequence[str] = ("action",)) -> None:
        self.root, self.layout, self.fps = Path(root), layout, fps
        self.schema, self.hf_meta = schema.with_metadata({b"huggingface": hf_meta}), hf_meta
        self.chunk, self.file = start.chunk, start.file
        self.ep_index, self.frame = start.episode_index, start.frame_index
        self.rows_in_file = 0
        self.writer: Any = None
        self.buffer: list[Any] = []
        self.buffered = 0
        self.meta_rows: list[dict[str, Any]] = []
        self.result = ShardResult(moments={k: [] for k in feature_keys}, dropped={k: 0 for k in feature_keys})

    def add(self, a32: np.ndarray, s32: np.ndarray | None, task_index: int, task_text: str,
            extras: dict[str, np.ndarray] | None = None) -> None:
        """Append one non-empty episode (T, d) float32 actions, (T, s) float32 states or None, and the
        writer's extra float features (T, k) by name (their keys are among ``feature_keys``)."""
        from fasttok.writers.lerobot import STATE_KEY, _frame_table
        from fasttok.writers.lerobot_stats import episode_stats_row, finite_block

        t = int(a32.shape[0])
        if self.writer is None or self.layout.starts_new_file(self.rows_in_file, t):
            self._open_next()
        table = _frame_table(a32, self.ep_index, self.frame, task_index, self.fps, "fixed_size_list", s32, extras)
        self.buffer.append(table)
        self.buffered += t
        self.rows_in_file += t
        if self.buffered >= ROW_GROUP_ROWS:
            self._flush()
        row: dict[str, Any] = {
            "episode_index": self.ep_index, "tasks": [task_text], "length": t,
            "data/chunk_index": self.chunk, "data/file_index": self.file,
            "dataset_from_index": self.frame, "dataset_to_index": self.frame + t,
        }
        frames = np.arange(t, dtype=np.float64)
        features: list[tuple[str, np.ndarray]] = [] if s32 is None else [(STATE_KEY, s32)]
        features += [("action", a32), *(extras or {}).items(), ("timestamp", frames / self.fps), ("frame_index", frames),
                     ("episode_index", np.full(t, float(self.ep_index))), ("index", self.frame + frames),
                     ("task_index", np.full(t, float(task_index)))]
        row.update(episode_stats_row(features))
        self.meta_rows.append(row)
        if len(self.meta_rows) >= META_BATCH:
            self._flush_meta()
        for key, values in (("action", a32), (STATE_KEY, s32), *(extras or {}).items()):
            if values is not None:
                block, dropped = finite_block(values)
                self.result.moments[key].append(block)
                self.result.dropped[key] += dropped
        self.ep_index += 1
        self.frame += t
        self.result.n_episodes += 1
        self.result.n_frames += t

    def _open_next(self) -> None:
        import pyarrow.parquet as pq

        if self.writer is not None:
            self._close_file()
            self.chunk, self.file = next_file(self.chunk, self.file, self.layout.chunks_size)
        path = self.root / V3_DATA_PATH.format(chunk_index=self.chunk, file_index=self.file)
        path.parent.mkdir(parents=True, exist_ok=True)
        # dictionary encoding only where values repeat (it costs a failed attempt on float and unique columns)
        self.writer = pq.ParquetWriter(path, self.schema, compression="snappy",
                                       use_dictionary=["episode_index", "task_index"])
        self.result.files.append(str(path))
        self.rows_in_file = 0

    def _flush(self) -> None:
        import pyarrow as pa

        if self.buffer:
            table = pa.concat_tables(self.buffer).replace_schema_metadata(self.schema.metadata)
            self.writer.write_table(table, row_group_size=max(table.num_rows, 1))
            self.buffer, self.buffered = [], 0

    def _flush_meta(self) -> None:
        import pyarrow as pa

        if self.meta_rows:
            self.result.meta.append(pa.Table.from_pylist(self.meta_rows))
            self.meta_rows = []

    def _close_file(self) -> None:
        self._flush()
        self.writer.close()
        self.writer = None

    def close(self) -> ShardResult:
        """Finish the last file; the result to merge."""
        if self.writer is not None:
            self._close_file()
        self._flush_meta()
        return self.result


def meta_row_bytes(table: Any) -> np.ndarray:
    """An estimate of each meta/episodes row's bytes: 8 per number, 4 per list, the task texts' UTF-8 bytes."""
    import pyarrow as pa

    fixed = 0
    for f in table.schema:
        if f.name == "tasks":
            continue
        if pa.types.is_list(f.type) and table.num_rows:
            fixed += 4 + 8 * len(table.column(f.name)[0].as_py())
        else:
            fixed += 8
    texts = table.column("tasks").to_pylist()
    return np.array([fixed + 4 + sum(len(t.encode()) + 4 for t in ts) for ts in texts], dtype=np.int64)


def write_episodes_meta(root: Path, tables: Sequence[Any], layout: Layout) -> list[Path]:
    """Write the meta/episodes files from the rows' tables (in episode order), split at the size limit.

    Rows are cut into files by :meth:`Layout.starts_new_file`'s rule on
    :func:`meta_row_bytes`, and into row groups of :data:`META_BATCH` rows
    from each file's start, so the files do not depend on how the rows were
    batched (one table or one per ``--workers`` task).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = [t for t in tables if t.num_rows]
    if not tables:
        return []
    schema = tables[0].schema
    table = pa.concat_tables([t.cast(schema) for t in tables])
    sizes = meta_row_bytes(table)
    bounds = [0]
    size = 0
    for i, b in enumerate(sizes):
        if size > 0 and size + int(b) >= layout.limit_bytes:
            bounds.append(i)
            size = 0
        size += int(b)
    bounds.append(table.num_rows)
    chunk = file = 0
    written: list[Path] = []
    for k, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
        if k:
            chunk, file = next_file(chunk, file, layout.chunks_size)
        part = table.slice(a, b - a)
        part = part.append_column("meta/episodes/chunk_index", pa.array(np.full(b - a, chunk, np.int64)))
        part = part.append_column("meta/episodes/file_index", pa.array(np.full(b - a, file, np.int64)))
        path = root / V3_EPISODES_PATH.format(chunk_index=chunk, file_index=file)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(part, path, row_group_size=META_BATCH)
        written.append(path)
    return written
