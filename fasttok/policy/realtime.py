"""The method's server and client on the wall clock, in one process: :class:`RealtimeRunner` (numpy and threads only).

``fasttok eval`` runs the realfast protocol on a simulated clock
(:mod:`fasttok.sim.protocols`); this module runs the same bookkeeping for a
real robot loop. The *client* is the caller's control loop: once per control
period it hands in the newest observation and executes the one action
:meth:`RealtimeRunner.step` pops from the action queue. The *server* is a
background thread that keeps re-planning: from the newest observation and
the queue's first m actions (the prefix) it asks the policy for the m
actions that follow them, A[m:2m], and appends them behind the prefix when
the decode lands. While the decode takes at most m control periods
(d ≤ m) the queue never runs dry and the robot never pauses.

::

    from fasttok.policy import Policy
    from fasttok.policy.realtime import RealtimeRunner

    policy = Policy.load("runs/pick")
    policy.warmup()                                      # compile before the robot moves
    runner = RealtimeRunner(policy, "pick up the puck", hold=lambda last: robot.hold_action(last))
    runner.start(robot.state(), wait=True)               # the first chunk is queued before the first step
    try:
        while robot.ok():                                # every 1 / fps seconds
            robot.apply(runner.step(robot.state()))
            rate.sleep()
    finally:
        runner.close()
    print(runner.stats())                                # underruns, measured delays in control steps, ...

Ticks are control periods, counted by calls to :meth:`step`; the runner has
no clock of its own, so it keeps whatever rate the caller's loop keeps. The
measured delay of a decode is the number of :meth:`step` calls between its
start and its landing. The policy is any object with ``horizon_steps`` and
``infer(obs, task, prefix) -> out`` with ``out.actions`` (m, d), ``out.valid``
and, without a prefix, ``out.next_actions`` (:class:`fasttok.policy.Policy`
is one). ``infer`` runs on the server thread only; a JAX decode releases
the GIL while it computes, but its Python parts (prompt, detokenization,
about 1 ms) share the interpreter with the control loop.

Landing, with k the ticks that passed while a decode ran:

* the first decode (no prefix) gives A[0:2m]; the robot held still while it
  ran, so the whole plan is queued;
* a prefix decode whose chunk lands in time (k ≤ m) is appended to the
  queue, which still holds the prefix's last m − k actions;
* a late one (k > m; the queue ran dry for k − m ticks) is queued without
  its first k − m actions, whose ticks have passed (``late_chunks``; the
  first one also warns, a RuntimeWarning naming the remedies);
* a failed decode (``valid`` False) appends nothing (``decode_failures``);
  when fewer than m actions are left, the next decode starts without a
  prefix and its plan replaces the queue, the k elapsed actions dropped
  (``restarts``).
"""

from __future__ import annotations

import threading
import time
import warnings
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import numpy as np

from fasttok.errors import InputError

Hold = Callable[[np.ndarray | None], np.ndarray]
"""``hold(last_action | None) -> (d,) action`` executed when the queue is empty (e.g. zero velocity, or the last
position target). ``last_action`` is the last action popped from the queue, None before the first."""


@dataclass
class RunnerStats:
    """Counts since :meth:`RealtimeRunner.start`; ticks are :meth:`RealtimeRunner.step` calls (control periods)."""

    ticks: int = 0
    initial_wait_ticks: int = 0
    """holds before the first chunk landed"""
    underruns: int = 0
    """holds after it: the queue ran dry"""
    inferences: int = 0
    """decodes that landed (valid or not)"""
    decode_failures: int = 0
    late_chunks: int = 0
    restarts: int = 0
    delays: list[int] = field(default_factory=list)
    """per landed decode, the ticks that passed while it ran (its measured delay d in control steps)"""
    latencies_ms: list[float] = field(default_factory=list)
    """per landed decode, the policy's own ``latency_ms`` (or the wall time of ``infer`` when it reports none)"""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class RealtimeRunner:
    """Asynchronous realfast execution of a prefix-conditioned policy: the caller's loop pops, a thread plans.

    ``policy``: see the module docstring (a ``realfast`` run; a ``fast``
    one cannot take a prefix and is refused). ``task``: the instruction.
    ``hold``: the action for a tick with an empty queue (see :data:`Hold`).
    ``action_dim``: d, checked against every chunk (default: the policy's
    ``action_dim``).
    """

    def __init__(self, policy: Any, task: str, *, hold: Hold, action_dim: int | None = None) -> None:
        if getattr(policy, "template", "realfast") != "realfast":
            raise InputError("RealtimeRunner needs a prefix-conditioned policy (template realfast); this one is "
                             f"'{policy.template}'", hint="train it with fasttok finetune --template realfast")
        if not callable(hold):
            raise InputError("hold must be a function hold(last_action) -> action")
        self.policy = policy
        self.task = task
        self.hold = hold
        self.m = int(policy.horizon_steps)
        dim = action_dim if action_dim is not None else getattr(policy, "action_dim", None)
        self.action_dim = None if dim is None else int(dim)
        self._cond = threading.Condition()
        self._queue: deque[np.ndarray] = deque()
        self._obs: Any = None
        self._obs_seq = 0  # observations handed in so far
        self._landed = False
        self._last: np.ndarray | None = None
        self._error: BaseException | None = None
        self._closed = False
        self._thread: threading.Thread | None = None
        self._stats = RunnerStats()

    # the client: the caller's control loop
    def start(self, obs: Any, *, wait: bool = False, timeout: float | None = None) -> "RealtimeRunner":
        """Start the server on observation ``obs``; with ``wait`` block until the first decode has landed
        (``timeout`` seconds at most: an InputError when it has not by then; a failed first decode queues
        nothing, and the next :meth:`step`'s observation starts another)."""
        if self._thread is not None:
            raise InputError("this runner was already started", hint="make a new RealtimeRunner for a new episode")
        with self._cond:
            self._obs, self._obs_seq = obs, 1
        self._thread = threading.Thread(target=self._serve, name="fasttok-realtime-server", daemon=True)
        self._thread.start()
        if wait:
            landed = self.wait_for_chunks(1, timeout)
            with self._cond:
                self._raise_error()
            if not landed:
                raise InputError(f"the first decode did not land within {timeout} s",
                                 hint="warm the policy up first (policy.warmup()) or allow a longer timeout")
        return self

    def step(self, obs: Any) -> np.ndarray:
        """One control period: hand in the newest observation, pop the action to execute now ((d,) robot units)."""
        with self._cond:
            self._raise_error()
            if self._thread is None:
                raise InputError("the runner is not running", hint="call runner.start(obs) before the control loop")
            self._obs, self._obs_seq = obs, self._obs_seq + 1
            self._stats.ticks += 1
            if self._queue:
                action = self._queue.popleft()
                self._last = action
            else:
                action = np.asarray(self.hold(self._last), dtype=np.float64)
                if self.action_dim is not None and action.shape != (self.action_dim,):
                    raise InputError(f"hold returned an action of shape {action.shape}; expected ({self.action_dim},)")
                if self._landed:
                    self._stats.underruns += 1
                else:
                    self._stats.initial_wait_ticks += 1
            self._cond.notify_all()
            return action

    def queued(self) -> np.ndarray:
        """(k, d) copy of the actions queued now, head first."""
        with self._cond:
            return np.array(list(self._queue)) if self._queue else np.zeros((0, self.action_dim or 0))

    def stats(self) -> RunnerStats:
        """A copy of the counts so far."""
        with self._cond:
            return RunnerStats(**asdict(self._stats))

    def wait_for_chunks(self, n: int, timeout: float | None = None) -> bool:
        """Block until ``n`` decodes have landed since start: True; False when ``timeout`` seconds pass first,
        the runner is closed or the server stopped on an error (the next :meth:`step` raises it)."""
        with self._cond:
            self._cond.wait_for(lambda: self._stats.inferences >= n or self._error is not None or self._closed,
                                timeout)
            return self._stats.inferences >= n

    def close(self, timeout: float | None = 10.0) -> None:
        """Stop the server: it exits after the decode in flight, if any (waiting ``timeout`` seconds for it).
        An error the server met is raised by :meth:`step`, never here."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)

    def __enter__(self) -> "RealtimeRunner":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _raise_error(self) -> None:
        """Raise the server's error, on every call once it has stopped on one (it plans no more)."""
        if self._error is not None:
            raise self._error

    # the server: one thread
    def _serve(self) -> None:
        seen = 0  # observation sequence number the last decode started from
        try:
            while True:
                with self._cond:
                    self._cond.wait_for(self._new_obs_since(seen))
                    if self._closed:
                        return
                    obs, seen, tick0 = self._obs, self._obs_seq, self._stats.ticks
                    kind, prefix = self._begin()
                t0 = time.perf_counter()
                out = self.policy.infer(obs, self.task, prefix)
                wall_ms = (time.perf_counter() - t0) * 1000.0
                with self._cond:
                    self._land(kind, out, self._stats.ticks - tick0, float(getattr(out, "latency_ms", wall_ms)))
                    self._cond.notify_all()
        except BaseException as exc:  # handed to the control loop: its next step() raises it
            with self._cond:
                self._error = exc
                self._cond.notify_all()

    def _new_obs_since(self, seen: int) -> Callable[[], bool]:
        return lambda: self._closed or self._obs_seq > seen

    def _begin(self) -> tuple[str, np.ndarray | None]:
        """(kind, prefix) of the next decode; truncates the queue to the prefix (the older plan beyond m is dropped)."""
        if not self._landed:
            return "first", None
        if len(self._queue) < self.m:
            return "restart", None
        while len(self._queue) > self.m:
            self._queue.pop()
        return "prefix", np.array(list(self._queue))

    def _land(self, kind: str, out: Any, k: int, latency_ms: float) -> None:
        s = self._stats
        s.inferences += 1
        s.delays.append(int(k))
        s.latencies_ms.append(latency_ms)
        if not bool(out.valid):
            s.decode_failures += 1
            return
        acts = self._chunk(out.actions)
        if kind != "prefix":
            nxt = getattr(out, "next_actions", None)
            if nxt is not None:
                acts = np.concatenate([acts, self._chunk(nxt)])
        if kind == "prefix":
            late = max(0, k - self.m)  # ticks of the new chunk that have already passed
            if late:
                s.late_chunks += 1
                if s.late_chunks == 1:
                    warnings.warn(f"a decode took {k} control steps, more than m = {self.m}: the queue ran dry and the "
                                  "robot held; lower the control rate, choose a smaller B (fasttok build-dp "
                                  "--latency-profile) or train a longer horizon", RuntimeWarning, stacklevel=2)
            if late:
                self._queue.clear()
            self._queue.extend(acts[late:])
        elif kind == "first":
            self._queue = deque(acts)
        else:  # restart: the plan replaces the queue, the elapsed ticks' actions dropped
            self._queue = deque(acts[k:])
            s.restarts += 1
        self._landed = True

    def _chunk(self, actions: Any) -> np.ndarray:
        a = np.asarray(actions, dtype=np.float64)
        if a.ndim != 2 or (self.action_dim is not None and a.shape[1] != self.action_dim):
            raise InputError(f"the policy returned actions of shape {a.shape}; expected (steps, {self.action_dim})")
        return a
