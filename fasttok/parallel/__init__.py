"""Parallel and distributed runs: the same per-shard map and the same exact merge, in 1..N processes or on Ray.

A run is a list of *tasks*, each a picklable ``(function, args)`` pair naming
a source by path + :class:`~fasttok.readers.ReadOptions` (never an open
reader: each task reopens its source) and a shard of it (episode positions,
or one file of a directory). :func:`run_tasks` runs them with an engine and
returns their results in task order; callers merge those results with exact
rules (histograms and counts add, error sums are
:class:`~fasttok.exactsum.ExactSum`), so the output does not depend on the
number of workers or on the engine.

Engines: ``local`` (default): ``workers == 1`` runs in this process;
``workers > 1`` uses a process pool of the ``forkserver`` context (``spawn``
where forkserver is missing), never ``fork`` (tokenizers' Rust thread pool
does not survive a fork). ``ray``: Ray tasks (the ``fasttok[ray]`` extra), on
the cluster at ``address`` or a local CPU-only instance started for the run.
"""

from fasttok.parallel.engine import (
    DEFAULT_WORKERS,
    Engine,
    Runner,
    check_engine,
    run_tasks,
    shard_positions,
)

__all__ = ["DEFAULT_WORKERS", "Engine", "Runner", "check_engine", "run_tasks", "shard_positions"]
