"""Shards of a LeRobot dataset that open only their own data files (``--workers``, Ray).

A shard is a list of episode positions (0-based, in the dataset's episode
order). The meta (v3.0 ``meta/episodes/*.parquet``: each episode's
``data/chunk_index``/``data/file_index``; v2.x ``meta/episodes.jsonl``: one
file per episode) says which data files hold them, so a worker reads only
those files, and only the columns it needs (the action keys and
``episode_index``; states and task indices when asked for). The natural
shards of a v3.0 dataset are its data files (:func:`file_shards`).

The mapping is trusted only where it is checked: the episodes are in file
order, every meta length is positive, for v3.0 every data file's row count
(its parquet footer) equals its episodes' meta lengths, and the opened files'
episode runs equal the meta's episodes (else
:class:`~fasttok.readers.lerobot_meta.ShardMismatch`). Where a check fails
:func:`open_positions` returns None and the caller opens the whole dataset
and takes the subset, which is always right, only slower.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from fasttok.episodes import Episodes
from fasttok.readers import ReadOptions
from fasttok.readers.lerobot import open_layout
from fasttok.readers.lerobot_meta import Layout, ShardMismatch, _read_json, read_layout


def _checked(root: Path, layout: Layout) -> bool:
    """True when the meta's episode → file mapping can be trusted without reading the data (module doc)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    ids, where = layout.meta_ids, layout.meta_file
    if ids is None or where is None or not ids:
        return False
    if any(b < a for a, b in zip(where, where[1:])):
        return False
    lengths = [layout.lengths.get(e, 0) for e in ids]
    if min(lengths) <= 0:
        return False
    if len(layout.files) == len(ids):  # v2.x: one file per episode; its run is checked when opened
        return True
    rows = np.bincount(np.asarray(where), weights=np.asarray(lengths, dtype=np.float64), minlength=len(layout.files))
    try:
        return all(pq.read_metadata(f).num_rows == int(n) for f, n in zip(layout.files, rows))
    except (OSError, pa.ArrowException):
        return False


def open_positions(path: Path, options: ReadOptions, positions: Sequence[int]) -> Episodes | None:
    """The episodes at ``positions`` of the dataset, reading only their data files; None when the meta
    cannot be trusted for that (the caller then opens the whole dataset)."""
    root = Path(path)
    info = _read_json(root / "meta" / "info.json")
    version, layout = read_layout(root, info)
    if not positions or not _checked(root, layout):
        return None
    assert layout.meta_ids is not None and layout.meta_file is not None
    ids, where = layout.meta_ids, layout.meta_file
    if min(positions) < 0 or max(positions) >= len(ids):
        return None
    wanted = sorted({where[p] for p in positions})
    keep = set(wanted)
    held = [i for i in range(len(ids)) if where[i] in keep]  # the episodes in those files, in order
    sub = Layout([layout.files[k] for k in wanted], layout.lengths, layout.tasks)
    try:
        episodes = open_layout(root, options, info, version, sub, expect_ids=[ids[i] for i in held])
    except ShardMismatch:
        return None
    if len(held) == len(set(positions)):
        return episodes
    rel = {p: n for n, p in enumerate(held)}
    return episodes.subset([rel[p] for p in sorted(set(positions))], "shard")


def file_shards(path: Path, options: ReadOptions, n_episodes: int) -> list[list[int]] | None:
    """The episode positions of each data file of a v3.0 dataset (several episodes per file), or None."""
    root = Path(path)
    info = _read_json(root / "meta" / "info.json")
    _, layout = read_layout(root, info)
    if layout.meta_ids is None or layout.meta_file is None or len(layout.meta_ids) != n_episodes:
        return None
    if len(layout.files) == len(layout.meta_ids) or not _checked(root, layout):
        return None
    shards: list[list[int]] = [[] for _ in layout.files]
    for pos, k in enumerate(layout.meta_file):
        shards[k].append(pos)
    return [s for s in shards if s]
