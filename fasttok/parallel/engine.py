"""The engines that run a list of picklable tasks: in process, in a local process pool, or as Ray tasks."""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any

from fasttok.errors import InputError

DEFAULT_WORKERS = 1
"""``--workers`` default: one process. One process already spreads the BPE encode over the cores
(``tokenizers``' own thread pool); workers add the rest (windows, DCT, error sums) at the cost of a
process start per worker (forkserver, modules preloaded: ≈0.3 s) and of each worker reopening its
source. On this shared 2-core machine the measuring phase took 0.58× the one-process time in one run
and more than 1× in others (load 3–9 from other work), so the default stays 1; ``benchmarks/workers.py``
prints the ratio for your machine."""

ENGINES = ("local", "ray")

Task = tuple[Callable[..., Any], tuple[Any, ...]]


@dataclass(frozen=True)
class Engine:
    """How to run tasks: ``name`` (``local`` or ``ray``), ``workers`` (local: processes; both: the number of
    shards a source is cut into) and ``address`` (Ray cluster address, None: start a local one)."""

    name: str = "local"
    workers: int = DEFAULT_WORKERS
    address: str | None = None

    def describe(self) -> dict[str, Any]:
        """For --json: {"name", "workers"} (keys that may differ between otherwise identical runs)."""
        return {"name": self.name, "workers": self.workers}


def check_engine(name: str = "local", workers: int = DEFAULT_WORKERS, address: str | None = None) -> Engine:
    """The :class:`Engine` for the CLI options (one-line InputError on a bad value, before any work)."""
    if name not in ENGINES:
        raise InputError(f"unknown --engine '{name}'", hint="use local or ray")
    if not isinstance(workers, int) or workers < 1:
        raise InputError(f"--workers must be ≥ 1, got {workers}", hint="e.g. --workers 2")
    if address is not None and name != "ray":
        raise InputError("--address applies to --engine ray only", hint="add --engine ray, or drop --address")
    if name == "ray":
        from fasttok.parallel.ray_engine import require_ray

        require_ray()
    return Engine(name, workers, address)


def shard_positions(n: int, n_shards: int) -> list[list[int]]:
    """Episode positions 0..n−1 in at most ``n_shards`` contiguous, nearly equal, non-empty shards."""
    n_shards = max(1, min(int(n_shards), int(n)))
    if n <= 0:
        return []
    bounds = [round(i * n / n_shards) for i in range(n_shards + 1)]
    return [list(range(bounds[i], bounds[i + 1])) for i in range(n_shards) if bounds[i + 1] > bounds[i]]


PRELOAD = ["fasttok.stats", "fasttok.parallel.tasks", "fasttok.readers", "scipy.fft"]
"""Modules the forkserver imports once, so that each worker starts with them loaded."""


def mp_context() -> multiprocessing.context.BaseContext:
    """forkserver where the platform has it (Linux), else spawn; never fork."""
    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
    if ctx.get_start_method() == "forkserver":
        ctx.set_forkserver_preload(PRELOAD)
    return ctx


def _worker_init() -> None:
    """In each worker: one core per process (the BPE's own thread pool would oversubscribe the cores)."""
    os.environ["TOKENIZERS_PARALLELISM"] = "false"
    os.environ.setdefault("RAYON_NUM_THREADS", "1")


class Runner:
    """An engine's workers, kept for several runs (``with Runner(engine) as r: r.run(tasks)``).

    The local pool (or the Ray instance this run started) is created on the
    first :meth:`run` with more than one task and closed on exit.
    """

    def __init__(self, engine: Engine | None = None) -> None:
        self.engine = engine or Engine()
        self._pool: ProcessPoolExecutor | None = None
        self._ray: Any = None

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._ray is not None:
            self._ray.close()
            self._ray = None

    def run(self, tasks: Sequence[Task], on_done: Callable[[int, Any], None] | None = None) -> list[Any]:
        """Run ``tasks`` (``(function, args)``, picklable, top-level functions); results in task order.

        ``on_done(index, result)`` is called in this process as each task
        finishes (progress). The first task to fail stops the run: its
        exception is raised here (a :class:`~fasttok.errors.FasttokError`
        keeps its one-line message).
        """
        if self.engine.name == "ray":
            from fasttok.parallel.ray_engine import RaySession

            if self._ray is None:
                self._ray = RaySession(self.engine)
            return self._ray.run(tasks, on_done)
        if self.engine.workers <= 1 or len(tasks) <= 1:
            results = []
            for i, (fn, args) in enumerate(tasks):
                results.append(fn(*args))
                if on_done:
                    on_done(i, results[-1])
            return results
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.engine.workers, mp_context=mp_context(),
                                             initializer=_worker_init)
        out: list[Any] = [None] * len(tasks)
        futures = {self._pool.submit(fn, *args): i for i, (fn, args) in enumerate(tasks)}
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_EXCEPTION)
                for fut in done:
                    out[futures[fut]] = fut.result()  # raises the task's exception
                    if on_done:
                        on_done(futures[fut], out[futures[fut]])
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise
        return out


def run_tasks(tasks: Sequence[Task], engine: Engine | None = None,
              on_done: Callable[[int, Any], None] | None = None) -> list[Any]:
    """:meth:`Runner.run` with workers started for this call only."""
    with Runner(engine) as runner:
        return runner.run(tasks, on_done)
