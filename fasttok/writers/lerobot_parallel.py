"""``convert --workers N`` to LeRobot v3.0: the data files written by N processes, the same bytes as one.

Each episode's length and task text come from what the reader already knows
(``Episodes.episode_lengths`` and ``tasks``: npz ``episode_ends``, a LeRobot
or parquet open pass), else from a first pass over the records; the files are then planned with the size rule of
:class:`~fasttok.writers.lerobot_files.Layout` (lengths only), the tasks
numbered in order of first use, and the files cut into at most N contiguous
runs of about equal frames. Each run is one task: it reopens the source
(a :class:`~fasttok.parallel.tasks.SourceRef` of the run's episode
positions) and writes its files with the same
:class:`~fasttok.writers.lerobot_files.ShardWriter` that one process uses,
starting at the run's first episode index, frame index and (chunk, file).
Each file is therefore written exactly as in one process (same row groups,
same bytes), and the per-episode results merge in episode order.

Memory per worker: one row group of frames plus the shard's meta rows; the
source's own (a reader that holds its arrays holds them in each worker).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from fasttok.errors import InputError
from fasttok.writers.lerobot_files import Layout, ShardResult, ShardStart, next_file


@dataclass(frozen=True)
class ShardSpec:
    """What a worker needs besides the source: where to write, from where, and the shared numbering."""

    root: str
    layout: Layout
    start: ShardStart
    fps: float
    d: int
    s: int | None
    schema: Any
    hf_meta: bytes
    task_ids: dict[str, int]
    task: str | None
    source: str
    expect_episodes: int
    expect_frames: int


def shard_task(ref: Any, spec: ShardSpec) -> ShardResult:
    """Write one run of files: reopen the episodes of ``ref`` and write them from ``spec.start``."""
    from fasttok.writers.lerobot import STATE_KEY, _episode_records, _iter_checked
    from fasttok.writers.lerobot_files import ShardWriter

    episodes = ref.open()
    factory, _ = _episode_records(episodes, spec.task)
    keys = ["action"] if spec.s is None else [STATE_KEY, "action"]
    writer = ShardWriter(Path(spec.root), spec.layout, spec.start, spec.fps, spec.schema, spec.hf_meta, keys)
    try:
        for a32, s32, text, _ in _iter_checked(factory, spec.d, spec.s, spec.source):
            if a32.shape[0] == 0:
                continue
            if text not in spec.task_ids:
                raise InputError(f"{spec.source}: a worker read task {text!r}, which the planning pass did not see",
                                 hint="the source must give the same episodes on every pass; or use --workers 1")
            writer.add(a32, s32, spec.task_ids[text], text)
    finally:
        result = writer.close()
    if (result.n_episodes, result.n_frames) != (spec.expect_episodes, spec.expect_frames):
        raise InputError(
            f"{spec.source}: a worker read {result.n_episodes} episode(s) / {result.n_frames} frame(s) where the "
            f"planning pass saw {spec.expect_episodes} / {spec.expect_frames}",
            hint="the source must give the same episodes on every pass; or use --workers 1")
    return result


def write_shards(records: Callable, root: Path, layout: Layout, fps: float, d: int, s: int | None, source: str,
                 schema: Any, hf_meta: bytes, runner: Any, shard_source: tuple[Any, str | None],
                 on_episode: Callable[[int], None] | None,
                 plan: tuple[list[int], list[str]] | None = None) -> tuple[list[ShardResult], dict[str, int]]:
    """Plan the files, write them in ``runner``'s workers; (results in episode order, task ids).

    ``plan``: each episode's steps and task text, known without reading the rows (see
    :func:`fasttok.writers.lerobot.planned_episodes`); without it a pass over ``records`` finds them.
    """
    ref, task = shard_source
    lengths, texts = plan if plan is not None else _read_plan(records)
    task_ids: dict[str, int] = {}
    for t, text in zip(lengths, texts):
        if t:
            task_ids.setdefault(text, len(task_ids))
    starts = layout.file_starts(lengths)
    if not starts:
        raise InputError(f"{source}: no non-empty episodes to write")
    n_runs = max(1, min(len(starts), runner.engine.workers))
    total = sum(lengths)
    # cut the files into n_runs contiguous runs of about total/n_runs frames each
    cum = [0] * (len(lengths) + 1)
    for i, t in enumerate(lengths):
        cum[i + 1] = cum[i] + t
    cuts = [0]
    for k in range(1, n_runs):
        target = total * k / n_runs
        best = min((i for i in range(1, len(starts)) if i > cuts[-1]), key=lambda i: abs(cum[starts[i]] - target),
                   default=None)
        if best is not None:
            cuts.append(best)
    cuts.append(len(starts))
    chunk_file = [(0, 0)]
    for _ in range(1, len(starts)):
        chunk_file.append(next_file(*chunk_file[-1], layout.chunks_size))
    specs: list[tuple[Any, ShardSpec]] = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        first = 0 if a == 0 else starts[a]
        stop = len(lengths) if b == len(starts) else starts[b]
        n_before = sum(1 for t in lengths[:first] if t)
        start = ShardStart(n_before, cum[first], *chunk_file[a])
        spec = ShardSpec(str(root), layout, start, fps, d, s, schema, hf_meta, task_ids, task, source, sum(1 for t in lengths[first:stop] if t), cum[stop] - cum[first])
        specs.append((_sub_ref(ref, first, stop), spec))
    done = [0]

    def progress(_i: int, result: ShardResult) -> None:
        done[0] += result.n_episodes
        if on_episode is not None:
            on_episode(done[0])

    results = runner.run([(shard_task, (r, sp)) for r, sp in specs], progress)
    return results, task_ids


def _read_plan(records: Callable) -> tuple[list[int], list[str]]:
    """(steps, task text) of each record, by a pass over them (the source's rows are read)."""
    from fasttok.writers.lerobot import DEFAULT_TASK

    lengths: list[int] = []
    texts: list[str] = []
    for rec in records():
        lengths.append(int(getattr(rec.actions, "shape", (len(rec.actions),))[0]))
        texts.append(str(rec.task) if rec.task else DEFAULT_TASK)
    return lengths, texts


def _sub_ref(ref: Any, first: int, stop: int) -> Any:
    """``ref`` restricted to the episode positions first..stop−1 (of its own positions when it has some)."""
    from dataclasses import replace

    own = ref.positions
    positions = tuple(range(first, stop)) if own is None else tuple(own[first:stop])
    return replace(ref, positions=positions)
