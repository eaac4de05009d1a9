"""The engines that run a list of picklable tasks: in process, in a local process pool, or as Ray tasks."""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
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


PRELOAD = ["fasttok.stats", "fasttok.parallel.tasks", "fasttok.readers"]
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
        keeps its one-line message). Every result is held until the end: for
        many tasks whose results are merged, use :meth:`imap`.
        """
        return list(self.imap(tasks, on_done))

    def imap(self, tasks: Sequence[Task], on_done: Callable[[int, Any], None] | None = None) -> Iterator[Any]:
        """The results of ``tasks`` one at a time, in task order, with a bounded number of tasks in flight.

        At most ``window`` tasks (4 per worker) are submitted ahead of the
        result being waited for, so a caller that merges each result as it
        comes holds a bounded number of them (a directory of 10,000 files
        never has 10,000 partial results alive). Errors as in :meth:`run`.
        """
        if self.engine.name == "ray":
            from fasttok.parallel.ray_engine import RaySession

            if self._ray is None:
                self._ray = RaySession(self.engine)
            yield from self._ray.imap(tasks, on_done, window=self.window)
            return
        if self.engine.workers <= 1 or len(tasks) <= 1:
            for i, (fn, args) in enumerate(tasks):
                result = fn(*args)
                if on_done:
                    on_done(i, result)
                yield result
            return
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.engine.workers, mp_context=mp_context(),
                                             initializer=_worker_init)
        pool = self._pool
        yield from ordered_window(len(tasks), lambda i: pool.submit(tasks[i][0], *tasks[i][1]), _wait_local,
                                  _cancel_local, self.window, on_done)

    @property
    def window(self) -> int:
        """Tasks kept in flight ahead of the next result: 4 per worker (workers stay busy while one lags)."""
        return 4 * max(1, self.engine.workers)


def _wait_local(pending: set) -> tuple[list[tuple[Any, Any]], set]:
    done, rest = wait(pending, return_when=FIRST_EXCEPTION)
    return [(fut, fut.result()) for fut in done], rest  # result() raises the task's exception


def _cancel_local(pending: set) -> None:
    for fut in pending:
        fut.cancel()


def ordered_window(n: int, submit: Callable[[int], Any], wait_some: Callable[[set], tuple[list, set]],
                   cancel: Callable[[set], None] | None, window: int,
                   on_done: Callable[[int, Any], None] | None = None) -> Iterator[Any]:
    """Results of tasks 0..n−1 in order: at most ``window`` submitted ahead of the next one to yield.

    ``submit(i)`` returns a handle; ``wait_some(pending)`` returns ([(handle, result), ...] finished, still
    pending) and raises a task's error; ``cancel(pending)`` drops the rest on an error or an early close
    (None: they are left to finish, their results unread).
    """
    index: dict[Any, int] = {}
    ready: dict[int, Any] = {}
    pending: set = set()
    submitted = 0
    try:
        for want in range(n):
            while submitted < n and submitted < want + window:
                handle = submit(submitted)
                index[handle] = submitted
                pending.add(handle)
                submitted += 1
            while want not in ready:
                done, pending = wait_some(pending)
                for handle, result in done:
                    i = index.pop(handle)
                    ready[i] = result
                    if on_done:
                        on_done(i, result)
            yield ready.pop(want)
    finally:  # an error, or the caller stopped early (generator closed): drop what is still queued
        if pending and cancel is not None:
            cancel(pending)


def run_tasks(tasks: Sequence[Task], engine: Engine | None = None,
              on_done: Callable[[int, Any], None] | None = None) -> list[Any]:
    """:meth:`Runner.run` with workers started for this call only."""
    with Runner(engine) as runner:
        return runner.run(tasks, on_done)
