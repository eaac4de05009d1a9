"""``--engine ray``: the same tasks as the local engine, as Ray tasks (the optional ``fasttok[ray]`` extra).

With ``address`` the run joins that cluster (``ray.init(address=...)``; every
node needs fasttok installed, the same version). Without it a local,
CPU-only Ray instance is started for the run, bound to the loopback
interface, without the dashboard, with ``workers`` CPUs, and shut down at
the end; an instance already running in this process (``ray.init`` called
by the caller) is used as it is and left running.

Task errors: a :class:`~fasttok.errors.FasttokError` raised in a task comes
back as the same one-line error (the class, message and hint travel; Ray's
traceback does not). The tasks still in flight are then left to finish and
their results dropped, never ``ray.cancel``-ed: in Ray 2.61 a cancel that
races with the task's own completion aborts the driver process
(``Check failed: it != submissible_tasks_.end()`` in
``TaskManager::CompletePendingTask``, exit status 1, nothing on stderr when
Ray's logging is off; ray-project/ray#54798 fixed one path of that race).
A local instance started for the run is shut down at the end anyway; on a
joined cluster the abandoned tasks run to completion.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any

from fasttok.errors import FasttokError, require_extra

_REMOTE: Any = None


def require_ray() -> Any:
    """The ``ray`` module, or :class:`~fasttok.errors.MissingExtraError` naming the ``ray`` extra."""
    return require_extra("ray", "ray")


def _call(fn: Callable[..., Any], args: tuple) -> tuple:
    """Run one task on a Ray worker: ("ok", result), or ("error", the FasttokError) (it pickles with its hint)."""
    try:
        return ("ok", fn(*args))
    except FasttokError as exc:
        return ("error", exc)


class RaySession:
    """A connection to Ray for one run (started locally or joined); :meth:`run` maps tasks, :meth:`close` ends it."""

    def __init__(self, engine: Any) -> None:
        global _REMOTE
        ray = require_ray()
        self.ray = ray
        self.started = False
        if not ray.is_initialized():
            if engine.address is not None:
                ray.init(address=engine.address, log_to_driver=False)
            else:
                ray.init(num_cpus=max(1, engine.workers), include_dashboard=False, _node_ip_address="127.0.0.1",
                         log_to_driver=False, configure_logging=False)
            self.started = True
        if _REMOTE is None:
            _REMOTE = ray.remote(num_cpus=1)(_call)
        self.remote = _REMOTE

    def run(self, tasks: Sequence[tuple], on_done: Callable[[int, Any], None] | None = None) -> list[Any]:
        """Every task's result in task order (``on_done`` as each finishes); the first error stops."""
        return list(self.imap(tasks, on_done, window=len(tasks) or 1))

    def imap(self, tasks: Sequence[tuple], on_done: Callable[[int, Any], None] | None = None,
             window: int = 8) -> Iterator[Any]:
        """Results in task order, one at a time, at most ``window`` tasks submitted ahead (see
        :func:`fasttok.parallel.engine.ordered_window`)."""
        from fasttok.parallel.engine import ordered_window

        ray = self.ray

        def wait_some(pending: set) -> tuple[list, set]:
            done, rest = ray.wait(list(pending), num_returns=1)
            out = []
            for ref in done:
                reply = ray.get(ref)
                if reply[0] == "error":
                    raise reply[1]
                out.append((ref, reply[1]))
            return out, set(rest)

        # cancel=None: tasks in flight after an error are left to finish, never ray.cancel-ed (module docstring)
        yield from ordered_window(len(tasks), lambda i: self.remote.remote(tasks[i][0], tuple(tasks[i][1])),
                                  wait_some, None, window, on_done)

    def close(self) -> None:
        if self.started:
            self.ray.shutdown()
            self.started = False
