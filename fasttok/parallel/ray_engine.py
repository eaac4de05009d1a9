"""``--engine ray``: the same tasks as the local engine, as Ray tasks (the optional ``fasttok[ray]`` extra).

With ``address`` the run joins that cluster (``ray.init(address=...)``; every
node needs fasttok installed, the same version). Without it a local,
CPU-only Ray instance is started for the run, bound to the loopback
interface, without the dashboard, with ``workers`` CPUs, and shut down at
the end; an instance already running in this process (``ray.init`` called
by the caller) is used as it is and left running.

Task errors: a :class:`~fasttok.errors.FasttokError` raised in a task comes
back as the same one-line error (the class, message and hint travel; Ray's
traceback does not).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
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
        """Submit every task, collect results in task order (``on_done`` as each finishes); the first error stops."""
        refs = [self.remote.remote(fn, tuple(args)) for fn, args in tasks]
        index = {ref: i for i, ref in enumerate(refs)}
        out: list[Any] = [None] * len(refs)
        pending = list(refs)
        try:
            while pending:
                done, pending = self.ray.wait(pending, num_returns=1)
                for ref in done:
                    reply = self.ray.get(ref)
                    if reply[0] == "error":
                        raise reply[1]
                    out[index[ref]] = reply[1]
                    if on_done:
                        on_done(index[ref], reply[1])
        except BaseException:
            for ref in pending:
                self.ray.cancel(ref)
            raise
        return out

    def close(self) -> None:
        if self.started:
            self.ray.shutdown()
            self.started = False
