"""The loop over evaluations × tasks × seeds, in this process or on the engine's workers, merged in a fixed order.

The unit of work is one block: (evaluation, task, consecutive seeds), a
picklable ``(run_block, args)`` task for :class:`fasttok.parallel.Runner`
(the local process pool or Ray). Each process builds a task's environment
once (:func:`sim_for`) and loads a policy once (``evaluate._POLICIES``), then
reuses them for every block it is given. Blocks come back in submission
order, so an evaluation's rows are in (task, seed) order whatever the number
of workers: with a fixed delay the report equals a one-process run, every
float included, except the planner's wall-time latencies (``latency_ms``),
which no two runs share. A measured delay depends on that wall time, so
there the episodes themselves may differ.

In this process (the local engine with one worker) a block is one episode,
so progress advances per episode; with workers, blocks are sized to give
about four per worker.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from fasttok.errors import InputError
from fasttok.sim.env import resolve_tasks
from fasttok.sim.evaluate import EvalConfig, EvalReport, _setup, check_config
from fasttok.sim.metrics import EpisodeRow, aggregate, episode_row

_SIMS: dict[tuple[str, int], Any] = {}
"""This process's environments by (task, episode limit in steps): built once, reset per episode."""


def sim_for(task: str, max_steps: int) -> Any:
    """This process's :class:`~fasttok.sim.env.SimTask` for ``task`` (built on first use)."""
    from fasttok.sim.env import SimTask

    key = (task, int(max_steps))
    if key not in _SIMS:
        _SIMS[key] = SimTask(task, max_steps=max_steps)
    return _SIMS[key]


def close_process_caches() -> None:
    """Close this process's environments and forget its loaded policies (end of a run in this process)."""
    from fasttok.sim import evaluate

    while _SIMS:
        _SIMS.popitem()[1].close()
    evaluate._POLICIES.clear()


@dataclass
class Block:
    """What one block sends back: the evaluation's settings, one row per episode (seed order), the queue
    trace of the block's first episode when it is the evaluation's first seed, the videos written."""

    settings: dict[str, Any]
    rows: list[EpisodeRow]
    trace: dict[str, Any] | None = None
    videos: list[str] = field(default_factory=list)


def run_block(config: EvalConfig, task: str, seeds: tuple[int, ...]) -> Block:
    """Episodes of ``task`` on the layouts ``seeds`` under ``config`` (a worker task; also run in process)."""
    from fasttok.sim.protocols import run_episode

    sim = sim_for(task, config.max_steps)
    setup = _setup(config, sim.fps)
    planner = setup.make_planner(task)
    perturb = None
    if config.perturb:
        from fasttok.sim.perturb import Perturber, PerturbSpec

        perturb = PerturbSpec.parse(config.perturb)
    rows: list[EpisodeRow] = []
    trace: dict[str, Any] | None = None
    videos: list[str] = []
    for seed in seeds:
        sim.reset(seed)
        reseed = getattr(planner, "reseed", None)
        if reseed is not None:  # a sampling policy draws from the episode's own seed, not from earlier episodes
            reseed(seed)
        after = Perturber(perturb, sim, seed) if perturb is not None else None
        recorder = None
        if config.video_dir and seed == config.seed:
            from fasttok.sim.video import EpisodeVideo

            recorder = EpisodeVideo(sim, Path(config.video_dir) / f"{task}_seed{seed}.mp4",
                                    size=config.video_size, title=f"{task} | {config.protocol}")
        try:
            text = sim.instruction if config.task_text == "instruction" else sim.name
            tr = run_episode(sim, planner, text, setup.protocol,
                             on_step=None if recorder is None else recorder.on_step, after_step=after)
        finally:
            if recorder is not None:
                videos.append(str(recorder.close()))
        rows.append(episode_row(task, seed, tr, config.max_steps, sim.dt))
        if seed == config.seed:
            trace = {"task": task, "seed": seed, "queue_len": tr.queue_len, "arrivals": tr.arrivals,
                     "perturbed_at": tr.perturbed_at}
    settings = dict(setup.settings)
    if perturb is not None:
        settings["perturb"] = perturb.describe()
    return Block(settings, rows, trace, videos)


def _in_process(engine: Any) -> bool:
    return engine.name == "local" and engine.workers <= 1


def seed_blocks(episodes: int, n_groups: int, engine: Any) -> list[list[int]]:
    """Episode indices 0..episodes−1 cut into blocks: one episode each in this process, else about
    four blocks per worker over the ``n_groups`` (evaluation, task) pairs."""
    from fasttok.parallel import shard_positions

    if _in_process(engine):
        return [[i] for i in range(episodes)]
    return shard_positions(episodes, max(1, math.ceil(4 * engine.workers / max(1, n_groups))))


def evaluate_configs(configs: Sequence[EvalConfig], engine: Any = None,
                     on_episode: Callable[[int, int], None] | None = None) -> list[EvalReport]:
    """One :class:`EvalReport` per config, run by ``engine`` (a :class:`fasttok.parallel.Engine`, default: this
    process). Every config is checked before any episode runs; ``on_episode(done, total)`` counts episodes."""
    from fasttok.parallel import Engine, Runner

    engine = engine or Engine()
    configs = [replace(c, tasks=tuple(resolve_tasks(list(c.tasks)))) for c in configs]
    for c in configs:
        check_config(c)
    if any(c.video_dir for c in configs):
        if not _in_process(engine):
            raise InputError("--video renders in this process only, not on --workers or Ray",
                             hint="drop --video, or run with --workers 1 and --engine local")
        from fasttok.sim.video import require_renderer

        require_renderer()
    units: list[tuple[Callable[..., Any], tuple[Any, ...]]] = []
    owner: list[int] = []
    for k, c in enumerate(configs):
        for task in c.tasks:
            for block in seed_blocks(c.episodes, len(configs) * len(c.tasks), engine):
                units.append((run_block, (c, task, tuple(c.seed + i for i in block))))
                owner.append(k)
    total = sum(len(c.tasks) * c.episodes for c in configs)
    done = 0

    def on_done(_i: int, block: Block) -> None:
        nonlocal done
        done += len(block.rows)
        if on_episode is not None:
            on_episode(done, total)

    try:
        with Runner(engine) as runner:
            blocks = runner.run(units, on_done)
    finally:
        close_process_caches()
    reports = []
    for k, c in enumerate(configs):
        mine = [b for b, o in zip(blocks, owner) if o == k]
        rows = [r for b in mine for r in b.rows]
        settings = dict(mine[0].settings)
        settings["tasks"] = list(c.tasks)
        settings["episodes_per_task"] = c.episodes
        if "perturb" in settings:  # after the tasks, where a one-process run has always put it
            settings["perturb"] = settings.pop("perturb")
        trace = next((b.trace for b in mine if b.trace is not None), None)
        per_task = {t: aggregate([r for r in rows if r.task == t]) for t in c.tasks}
        reports.append(EvalReport(settings, aggregate(rows), per_task, rows, trace,
                                  [v for b in mine for v in b.videos]))
    return reports
