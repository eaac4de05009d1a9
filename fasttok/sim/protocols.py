"""Execution protocols on a simulated clock: sync, realfast, naive-async, restricted.

Time is counted in control steps (ticks) t = 0, 1, ... Each tick, in order:

1. *arrival*: an inference started at tick t0 with delay d lands at tick t0 + d;
2. *start*: an idle server starts the next inference from the newest
   observation (the one before tick t's action) — at most one start per tick;
   with d = 0 it lands at once;
3. *execute*: the robot executes the queue's head, or the no-op (zero xyz,
   last gripper held) when the queue is empty. A no-op before the first
   chunk landed counts as **initial wait** (every protocol has one); after
   it, as a **pause**; in the asynchronous protocols a pause is an
   **underrun** (the queue ran dry).

The queue ``Q`` holds the actions for ticks t, t+1, ...; its head is the
action about to execute, so a prefix Q[0:m] taken at tick t covers ticks
t … t+m−1 and a chunk landing by tick t+m (d ≤ m) arrives in time
(the delay rule of :mod:`fasttok.constraints.latency`: d = ⌊(latency + ε)/Δt⌋ + 1).

Protocols (m = ``planner.horizon_steps``, s = ``execute_steps``):

``sync``
    think-then-move: when the queue is empty, plan from the observation; the
    robot holds the no-op for d ticks; execute the first s actions open-loop.
``realfast``
    the paper's server/client: the first inference has no prefix and gives
    A[0:2m]; then, as soon as one lands, the next starts with prefix Q[0:m],
    the queue is truncated to that prefix (the older plan beyond m is
    dropped), and the m actions that follow the prefix are appended when it
    lands. The queue never empties while d ≤ m. (If a failed decode leaves
    fewer than m queued, the next inference starts without a prefix and its
    plan replaces the queue, its first d actions dropped: a *restart*.)
``naive-async``
    asynchronous without prefix: each inference plans a whole chunk from the
    observation at its start; when it lands, it replaces the queue with its
    first d actions dropped; the next starts at once.
``restricted``
    the paper's simulated LIBERO protocol: inference every s ticks (s = the
    delay's upper bound), each conditioned on the queue's m-step prefix;
    realfast whose chunks land max(s, d) ticks after their start — with a
    fixed delay it equals realfast at delay s.

A failed decode (``Plan.valid`` False) appends nothing and is counted.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol as _Protocol

import numpy as np

from fasttok.constraints.latency import delay_steps
from fasttok.errors import InputError
from fasttok.sim.planners import Plan, Planner

PROTOCOLS = ("sync", "realfast", "naive-async", "restricted")
ASYNC = frozenset({"realfast", "naive-async", "restricted"})


class SimLike(_Protocol):
    """What a protocol needs from a simulator (``fasttok.sim.env.SimTask`` is one)."""

    obs: np.ndarray
    max_steps: int

    def step(self, action: np.ndarray) -> tuple[np.ndarray, bool]: ...

    def noop(self) -> np.ndarray: ...


@dataclass(frozen=True)
class DelayModel:
    """Inference delay in control steps: ``fixed_steps`` d, or measured latency by build-dp's delay rule (⌊(δ + ε)/Δt⌋ + 1).

    Measured: d = ⌈(latency + ``external_latency_s``) / ``period_s``⌉ with the
    planner's own latency (ms) per inference.
    """

    fixed_steps: int | None = 0
    period_s: float = 0.0125
    external_latency_s: float = 0.0

    def __post_init__(self) -> None:
        if self.fixed_steps is not None and self.fixed_steps < 0:
            raise InputError(f"--delay-steps must be ≥ 0, got {self.fixed_steps}")
        if self.period_s <= 0:
            raise InputError(f"the control period must be positive, got {self.period_s * 1000:g} ms")
        if self.external_latency_s < 0:
            raise InputError(f"the external latency must be ≥ 0, got {self.external_latency_s * 1000:g} ms")

    def steps(self, latency_ms: float) -> int:
        if self.fixed_steps is not None:
            return int(self.fixed_steps)
        return delay_steps(latency_ms / 1000.0 + self.external_latency_s, self.period_s)

    def describe(self) -> str:
        if self.fixed_steps is not None:
            return f"fixed {self.fixed_steps} step(s)"
        return (f"measured: floor((latency + {self.external_latency_s * 1000:g} ms) / "
                f"{self.period_s * 1000:g} ms) + 1")


@dataclass(frozen=True)
class ProtocolConfig:
    """``name`` one of :data:`PROTOCOLS`; ``execute_steps`` s (sync: open-loop steps, default m; restricted:
    the inference period, default the fixed delay, else m)."""

    name: str
    execute_steps: int | None = None
    delay: DelayModel = field(default_factory=DelayModel)

    def __post_init__(self) -> None:
        if self.name not in PROTOCOLS:
            raise InputError(f"unknown protocol '{self.name}'", hint=f"use one of: {', '.join(PROTOCOLS)}")
        if self.execute_steps is not None and self.execute_steps < 1:
            raise InputError(f"--execute must be ≥ 1 step, got {self.execute_steps}")


@dataclass
class StepInfo:
    """One tick, for callbacks (video, tests): ``queue`` holds the actions left after this tick's pop."""

    t: int
    action: np.ndarray
    noop: bool
    waiting: bool
    arrived: bool
    started: bool
    queue: tuple[np.ndarray, ...]
    success: bool


@dataclass
class EpisodeTrace:
    """What happened in one episode; ticks are control steps."""

    success: bool = False
    steps: int = 0
    steps_to_success: int | None = None
    initial_wait_steps: int = 0
    pauses: int = 0
    underruns: int = 0
    inferences: int = 0
    decode_failures: int = 0
    restarts: int = 0
    late_chunks: int = 0
    """restricted: chunks whose delay exceeded s."""
    latencies_ms: list[float] = field(default_factory=list)
    tokens: list[int] = field(default_factory=list)
    delays: list[int] = field(default_factory=list)
    queue_len: list[int] = field(default_factory=list)
    """queue length per tick, before the pop."""
    arrivals: list[int] = field(default_factory=list)
    perturbed_at: int | None = None


@dataclass
class _Pending:
    arrival: int
    start: int
    plan: Plan
    kind: str  # "first" | "prefix" | "restart" | "chunk"


def run_episode(
    sim: SimLike,
    planner: Planner,
    task: str,
    config: ProtocolConfig,
    *,
    on_step: Callable[[StepInfo], None] | None = None,
    after_step: Callable[[int, Any], bool] | None = None,
) -> EpisodeTrace:
    """Run one episode of ``sim`` (already reset) under ``config``; ``task`` is the planner's instruction.

    ``after_step(t, sim)`` runs after each executed step (a perturbation);
    its first True is recorded as ``perturbed_at``.
    """
    name = config.name
    m = int(planner.horizon_steps)
    delay = config.delay
    s = int(config.execute_steps or (delay.fixed_steps if name == "restricted" and delay.fixed_steps else m))
    if name in ("realfast", "restricted") and not planner.supports_prefix:
        raise InputError(f"protocol {name} needs a prefix-conditioned (realfast) policy; this one cannot take a prefix",
                         hint="use --protocol sync or naive-async")
    planner.start_episode(sim)
    tr = EpisodeTrace()
    q: deque[np.ndarray] = deque()
    pending: _Pending | None = None
    landed = False  # a first chunk has landed
    is_async = name in ASYNC

    def start(t: int) -> _Pending:
        nonlocal q
        kind = "chunk"
        prefix = None
        if name in ("realfast", "restricted"):
            if not landed:
                kind = "first"
            elif len(q) >= m:
                kind = "prefix"
                while len(q) > m:  # truncate to the prefix: the older plan beyond m is dropped
                    q.pop()
                prefix = np.asarray(q)
            else:
                kind = "restart"
        plan = planner.plan(sim.obs, task, prefix)
        d = delay.steps(plan.latency_ms)
        tr.inferences += 1
        tr.latencies_ms.append(float(plan.latency_ms))
        tr.tokens.append(int(plan.n_tokens))
        tr.delays.append(d)
        if name == "restricted":
            if d > s:
                tr.late_chunks += 1
            d = max(d, s)
        return _Pending(t + d, t, plan, kind)

    def land(p: _Pending) -> bool:
        nonlocal q, landed
        if not p.plan.valid:
            tr.decode_failures += 1
            return False
        acts = p.plan.actions
        if p.kind == "prefix":
            q.extend(acts)
        elif p.kind == "first":
            q = deque(acts)
        elif name == "sync":
            q = deque(acts[:s])
        else:  # naive-async chunk or a realfast restart: replace, the elapsed ticks' actions dropped
            q = deque(acts[p.arrival - p.start:])
            tr.restarts += p.kind == "restart"
        landed = True
        tr.arrivals.append(p.arrival)
        return True

    for t in range(int(sim.max_steps)):
        arrived = started = False
        if pending is not None and pending.arrival <= t:
            arrived = land(pending)
            pending = None
        if pending is None and (is_async or not q):
            pending = start(t)
            started = True
            if pending.arrival <= t:
                arrived = land(pending) or arrived
                pending = None
        tr.queue_len.append(len(q))
        waiting = False
        if q:
            action = q.popleft()
            noop = False
        else:
            action = sim.noop()
            noop = True
            if landed:
                tr.pauses += 1
                tr.underruns += is_async
            else:
                tr.initial_wait_steps += 1
                waiting = True
        _, success = sim.step(action)
        tr.steps = t + 1
        if after_step is not None and after_step(t, sim) and tr.perturbed_at is None:
            tr.perturbed_at = t
        if on_step is not None:
            on_step(StepInfo(t, np.asarray(action), noop, waiting, arrived, started, tuple(q), bool(success)))
        if success:
            tr.success = True
            tr.steps_to_success = t + 1
            break
    return tr
