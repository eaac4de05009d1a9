"""The method's server and client on the wall clock, in one process: :class:`RealtimeRunner` (numpy and threads only).

``fasttok eval`` runs the realfast protocol on a simulated clock
(:mod:`fasttok.sim.protocols`); this module runs the same bookkeeping for a
real robot loop. The *client* is the caller's control loop: once per control
period it hands in the newest observation and executes the one action
:meth:`RealtimeRunner.step` pops from the action queue. The *server* is a
background thread that keeps re-planning: at the first step after its
previous decode landed, from that step's observation and the queue's first m
actions (the prefix), it asks the policy for the m actions that follow them,
A[m:2m], and appends them behind the prefix when the decode lands. (The paper's
server restarts at once with the observation its client cached last, up to a
period old; starting at the next step instead keeps the observation fresh, so
the deadline's full m periods count from it, as in ``fasttok eval``'s
discrete ticks, at the cost of up to one idle period per decode.) While the decode takes at most m control periods
(d ≤ m) the queue never runs dry and the robot never pauses.

::

    from fasttok.policy import Policy
    from fasttok.policy.realtime import RealtimeRunner

    policy = Policy.load("runs/pick")
    policy.warmup()                                      # compile before the robot moves
    runner = RealtimeRunner(policy, "pick up the puck", hold=lambda last: robot.hold_action(last))
    with runner.start(robot.state(), wait=True):         # the first chunk is queued before the first step
        while robot.ok():                                # every 1 / fps seconds
            robot.apply(runner.step(robot.state()))
            rate.sleep()                                 # a sleep, not a spin: the server needs the GIL
    print(runner.stats())                                # underruns, measured delays in control steps, ...

Ticks are control periods, counted by calls to :meth:`step`; the runner has
no clock of its own, so it keeps whatever rate the caller's loop keeps. The
measured delay d of a decode is counted in :meth:`step` calls (below). The
policy is any object with ``horizon_steps`` and ``infer(obs, task, prefix)
-> out`` with ``out.actions`` (m, d), ``out.valid`` and, without a prefix,
``out.next_actions`` (:class:`fasttok.policy.Policy` is one). ``infer`` runs on the server thread only; a JAX decode releases
the GIL while it computes, but its Python parts (prompt, detokenization,
about 1 ms) share the interpreter with the control loop.

Ticks: step t hands in o_t (the state before a_t is executed) and pops
a_t. A decode started from o_t gets the prefix A[t:t+m] (a_t, already being
executed, and the m − 1 actions queued behind it; the queue is truncated to
those) and plans A[t+m:t+2m]. If k more steps pass before it lands, its delay
is d = k + 1 control steps (the ticks from o_t to the first one it can
fill; the rule of build-dp's latency profile), and it lands:

* in time (d ≤ m): appended behind what is left of the prefix;
* late (d > m): the queue ran dry for d − m ticks and the robot held
  (``underruns``); the chunk is appended whole, to run from where the robot
  stopped (``late_chunks``; the first decode with d > m also warns, a
  RuntimeWarning naming the remedies);
* failed (``valid`` False): nothing is appended (``decode_failures``). The
  queue was truncated to the prefix when the decode started, so only the
  prefix's rest is left.

A decode starts without a prefix when step t held (the queue was empty) or
fewer than m − 1 actions are queued behind a_t: its plan, A[t:t+2m],
replaces the queue without its first d actions, whose ticks the robot spent
on the old queue (``restarts``). The first decode, from
:meth:`RealtimeRunner.start`'s observation, has no prefix either; the robot
holds still while it runs (``initial_wait_ticks``), so its whole plan A[0:2m]
is queued, and its delay is the k holds (d = k: no action was executed at
``start``'s observation). These are the rules of ``fasttok eval --protocol
realfast`` on its simulated clock.
"""

from __future__ import annotations

import copy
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
        self._last: np.ndarray | None = None  # the last action popped from the queue (hold's argument)
        self._obs_action: np.ndarray | None = None  # the action executed at the newest observation's tick
        self._obs_held = False  # that action was a hold (the queue was empty)
        self._stepping: int | None = None  # the thread inside step() (hold() runs there, under the lock)
        self._warned = False
        self._error: BaseException | None = None
        self._reported = False  # the error has been raised to the caller once
        self._closed = False
        self._thread: threading.Thread | None = None
        self._stats = RunnerStats()

    # the client: the caller's control loop
    def start(self, obs: Any, *, wait: bool = False, timeout: float | None = None) -> "RealtimeRunner":
        """Start the server on observation ``obs`` (the first decode, no prefix, starts at once).

        With ``wait``, block until that decode has landed, at most
        ``timeout`` seconds (None: no limit). When it does not land in time,
        fails to decode or raises, the runner is closed and an InputError (or
        the server's error) is raised: make a new runner to try again.
        """
        if self._thread is not None:
            raise InputError("this runner was already started", hint="make a new RealtimeRunner for a new episode")
        with self._cond:
            self._obs, self._obs_seq = obs, 1
        self._thread = threading.Thread(target=self._serve, name="fasttok-realtime-server", daemon=True)
        self._thread.start()
        if wait:
            try:
                done = self.wait_for_chunks(1, timeout)
            except BaseException:  # Ctrl-C while waiting: leave no server behind
                self.close(timeout=0, raise_error=False)
                raise
            with self._cond:
                failed = done and not self._landed
                error = self._error
            if error is not None or not done or failed:
                self.close(timeout=0, raise_error=False)
                if error is not None:
                    self._reported = True
                    raise error
                if failed:
                    raise InputError("the first decode did not give a valid chunk (decode failure)",
                                     hint="check the run's tables (fasttok build-dp) and the observation's units")
                raise InputError(f"the first decode did not land within {timeout} s",
                                 hint="warm the policy up first (policy.warmup()) or allow a longer timeout")
        return self

    def step(self, obs: Any) -> np.ndarray:
        """One control period: hand in the newest observation ``obs`` (the state before the action returned is
        executed) and pop the action to execute now ((d,) robot units), or ``hold(last)`` when none is queued.

        The returned array is a copy: changing it (clipping, say) does not change the a_t that the next
        decode's prefix holds. Runs under the runner's lock with ``hold``: keep ``hold`` quick. Raises the
        error the server stopped on (on every call from then on), and an InputError after :meth:`close`.
        """
        with self._cond:
            self._raise_error()
            if self._thread is None:
                raise InputError("the runner is not running", hint="call runner.start(obs) before the control loop")
            if self._closed:
                raise InputError("the runner is closed", hint="make a new RealtimeRunner for a new episode")
            if self._queue:
                action = self._queue.popleft()
                self._last = action
                held = False
            else:
                self._stepping = threading.get_ident()
                try:
                    action = np.array(self.hold(self._last), dtype=np.float64)
                finally:
                    self._stepping = None
                if self.action_dim is not None and action.shape != (self.action_dim,):
                    raise InputError(f"hold returned an action of shape {action.shape}; expected ({self.action_dim},)")
                held = True
            self._stats.ticks += 1
            if held and self._landed:
                self._stats.underruns += 1
            elif held:
                self._stats.initial_wait_ticks += 1
            self._obs, self._obs_seq, self._obs_action, self._obs_held = obs, self._obs_seq + 1, action, held
            self._cond.notify_all()
            return action.copy()

    def queued(self) -> np.ndarray:
        """(k, d) copy of the actions queued now, head first (the action of the next :meth:`step` first)."""
        with self._cond:
            return np.array(list(self._queue)) if self._queue else np.zeros((0, self.action_dim or 0))

    def stats(self) -> RunnerStats:
        """A copy of the counts so far."""
        with self._cond:
            return RunnerStats(**asdict(self._stats))

    @property
    def error(self) -> BaseException | None:
        """The exception the server stopped on, or None while it runs (or after it stopped cleanly)."""
        with self._cond:
            return self._error

    def wait_for_chunks(self, n: int, timeout: float | None = None) -> bool:
        """Block until ``n`` decodes have landed since start (valid or not): True; False when ``timeout`` seconds
        pass first, the runner is closed or the server stopped on an error (:meth:`step` raises it)."""
        with self._cond:
            self._cond.wait_for(lambda: self._stats.inferences >= n or self._error is not None or self._closed,
                                timeout)
            return self._stats.inferences >= n

    def close(self, timeout: float | None = 10.0, *, raise_error: bool = True) -> bool:
        """Stop the server: it exits after the decode in flight, if any, waited for ``timeout`` seconds.

        Returns True when the server has stopped (False: a decode outlived the timeout, or close was called
        from inside ``hold``; the decode lands nowhere, as :meth:`step` refuses a closed runner, and an error
        it raises after that is kept in :attr:`error` only). With ``raise_error``, an error the server
        stopped on that no :meth:`step` has raised yet is raised here, so none is lost.
        """
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if (self._thread is not None and self._thread is not threading.current_thread()
                and self._stepping != threading.get_ident()):  # not from inside hold(), which holds the lock
            self._thread.join(timeout)
        stopped = self._thread is None or not self._thread.is_alive()
        with self._cond:
            if raise_error and self._error is not None and not self._reported:
                self._reported = True
                raise self._error
        return stopped

    def __enter__(self) -> "RealtimeRunner":
        return self

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        self.close(raise_error=exc_type is None)  # an exception on its way out is not replaced by the server's

    def _raise_error(self) -> None:
        """Raise the server's error: the first time itself, with its traceback; then a copy on every call
        (the original, in :attr:`error`, keeps its traceback)."""
        if self._error is not None:
            if self._reported:
                raise copy.copy(self._error).with_traceback(None) from None
            self._reported = True
            raise self._error

    # the server: one thread
    def _serve(self) -> None:
        seen = 0  # observations handed in when the last decode started or landed, whichever came later
        try:
            while True:
                with self._cond:
                    self._cond.wait_for(self._new_obs_since(seen))
                    if self._closed:
                        return
                    obs, seen, tick0 = self._obs, self._obs_seq, self._stats.ticks
                    kind, prefix = self._begin()
                    from_step = self._obs_action is not None  # a_t was executed at o_t's tick
                t0 = time.perf_counter()
                out = self.policy.infer(obs, self.task, prefix)
                wall_ms = (time.perf_counter() - t0) * 1000.0
                with self._cond:
                    if self._closed:
                        return
                    k = self._stats.ticks - tick0
                    first_late = self._land(kind, out, k + 1 if from_step else k,
                                            float(getattr(out, "latency_ms", wall_ms)))
                    seen = self._obs_seq  # the next decode starts at the next step, from a fresh observation
                    self._cond.notify_all()
                if first_late is not None:  # outside the lock: a warning handler must not stall the control loop
                    warnings.warn(f"a decode took d = {first_late} control steps, more than m = {self.m}: the queue "
                                  "ran dry and the robot held; lower the control rate, choose a smaller B (fasttok "
                                  "build-dp --latency-profile) or train a longer horizon", RuntimeWarning, stacklevel=1)
        except BaseException as exc:  # handed to the control loop: its next step() raises it
            with self._cond:
                self._error = exc
                self._cond.notify_all()

    def _new_obs_since(self, seen: int) -> Callable[[], bool]:
        return lambda: self._closed or self._obs_seq > seen

    def _begin(self) -> tuple[str, np.ndarray | None]:
        """(kind, prefix) of the next decode, from the newest observation o_t, handed in by the step that
        executed a_t: the prefix is A[t:t+m] = a_t and the first m − 1 queued actions, and the queue is
        truncated to those m − 1 (the older plan beyond them is dropped)."""
        if not self._landed:
            return "first", None
        if self._obs_action is None or self._obs_held or len(self._queue) < self.m - 1:
            return "restart", None
        while len(self._queue) > self.m - 1:
            self._queue.pop()
        return "prefix", np.array([self._obs_action, *self._queue])

    def _land(self, kind: str, out: Any, d: int, latency_ms: float) -> int | None:
        """Queue a landed decode of delay ``d`` (control steps); returns d when it is the first one late (d > m)."""
        s = self._stats
        valid = bool(out.valid)
        if valid:  # a chunk of the wrong shape stops the server before anything is counted or queued
            acts = self._chunk(out.actions, self.m)
            if kind != "prefix":
                acts = np.concatenate([acts, self._chunk(getattr(out, "next_actions", None), self.m)])
        s.inferences += 1
        s.delays.append(int(d))
        s.latencies_ms.append(latency_ms)
        if not valid:
            s.decode_failures += 1
            return None
        first_late = None
        if d > self.m and kind != "first" and not self._warned:
            self._warned, first_late = True, d
        if kind == "prefix":  # a late one runs whole from where the robot stopped, as in eval
            s.late_chunks += d > self.m
            self._queue.extend(acts)
        elif kind == "first":  # the robot held still while it ran: the whole plan is queued
            self._queue = deque(acts)
        else:  # restart: the plan (from o_t, for ticks t, t+1, ...) replaces the queue, the elapsed ticks dropped
            self._queue = deque(acts[d:])
            s.restarts += 1
        self._landed = True
        return first_late

    def _chunk(self, actions: Any, steps: int) -> np.ndarray:
        """(steps, d) float64 of one chunk the policy returned, or an InputError naming the shape expected."""
        if actions is None:
            raise InputError("the policy's first decode returned no next_actions: a realfast decode without a prefix "
                             "gives A[0:m] and A[m:2m]")
        a = np.asarray(actions, dtype=np.float64)
        if a.ndim != 2 or a.shape[0] != steps or (self.action_dim is not None and a.shape[1] != self.action_dim):
            raise InputError(f"the policy returned actions of shape {a.shape}; expected ({steps}, "
                             f"{self.action_dim if self.action_dim is not None else 'd'})")
        return a
