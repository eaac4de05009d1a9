"""What the execution protocols call to get actions: the small ``Planner`` interface.

A planner answers ``plan(obs, task, prefix) -> Plan``:

* ``prefix`` None (an episode start, sync, naive-async): a whole chunk of
  ``first_steps`` actions planned from ``obs``;
* ``prefix`` (m, d) (realfast, restricted): the ``horizon_steps`` = m actions
  that follow the queued prefix, A[m:2m].

``Plan.latency_ms`` is the planner's own wall time (ms); protocols turn it
into control steps only when the delay is measured, not fixed. Lengths are in
control steps.

* :class:`ExpertPlanner`: Meta-World's scripted expert, rolled forward in a
  copy of the simulator (after the prefix) — an upper bound that separates
  protocol effects from policy quality.
* :class:`PolicyPlanner`: wraps ``fasttok.policy.Policy`` (imported lazily by
  :func:`load_policy_planner`; the sim package is the only one that knows
  both).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from fasttok.errors import InputError


@dataclass
class Plan:
    """A planner's answer: ``actions`` (k, d) in robot units; ``valid`` False for a failed decode."""

    actions: np.ndarray
    valid: bool = True
    latency_ms: float = 0.0
    n_tokens: int = 0


class Planner(Protocol):
    """``horizon_steps``: m (prefix length and chunk length after a prefix); ``first_steps``: a no-prefix chunk."""

    horizon_steps: int
    first_steps: int
    supports_prefix: bool

    def start_episode(self, sim: Any) -> None: ...

    def plan(self, obs: np.ndarray, task: str, prefix: np.ndarray | None) -> Plan: ...


class ExpertPlanner:
    """The scripted expert as a chunking planner (see :meth:`fasttok.sim.experts.Expert.plan`)."""

    supports_prefix = True

    def __init__(self, expert: Any, horizon_steps: int, first_steps: int | None = None) -> None:
        if horizon_steps < 1:
            raise InputError(f"the horizon must be ≥ 1 step, got {horizon_steps}")
        self.expert = expert
        self.horizon_steps = int(horizon_steps)
        self.first_steps = int(first_steps if first_steps is not None else 2 * horizon_steps)
        self.sim: Any = None

    def start_episode(self, sim: Any) -> None:
        self.sim = sim

    def plan(self, obs: np.ndarray, task: str, prefix: np.ndarray | None) -> Plan:
        t0 = time.perf_counter()
        n = self.first_steps if prefix is None else self.horizon_steps
        actions = self.expert.plan(self.sim, n, prefix)
        return Plan(actions, True, (time.perf_counter() - t0) * 1000.0, 0)


class PolicyPlanner:
    """A ``fasttok.policy.Policy`` (policy contract §6) behind the Planner interface.

    Without a prefix a ``realfast`` policy decodes both chunks: the plan is
    A[0:m] followed by ``next_actions`` A[m:2m] (2m steps); a ``fast`` policy
    gives its H steps and cannot take a prefix.
    """

    def __init__(self, policy: Any) -> None:
        self.policy = policy
        self.horizon_steps = int(policy.horizon_steps)
        self.template = str(getattr(policy, "template", "realfast"))
        self.supports_prefix = self.template != "fast"
        self.first_steps = 2 * self.horizon_steps if self.supports_prefix else self.horizon_steps

    def start_episode(self, sim: Any) -> None:
        pass

    def reseed(self, seed: int) -> None:
        """Draw an episode's samples (τ > 0) from its layout seed, so no episode depends on the ones run before
        it in the same process (the evaluation's results do not depend on --workers)."""
        reseed = getattr(self.policy, "reseed", None)
        if reseed is not None:
            reseed(seed)

    def plan(self, obs: np.ndarray, task: str, prefix: np.ndarray | None) -> Plan:
        out = self.policy.infer(obs, task, prefix)
        actions = np.asarray(out.actions, dtype=np.float64)
        nxt = getattr(out, "next_actions", None)
        if prefix is None and nxt is not None:
            actions = np.concatenate([actions, np.asarray(nxt, dtype=np.float64)])
        return Plan(actions, bool(out.valid), float(out.latency_ms), int(out.n_tokens))


def load_policy_planner(
    run: str,
    *,
    n_samples: int = 1,
    temperature: float = 0.0,
    constraint_mode: str = "exact",
    tables: Any = None,
) -> PolicyPlanner:
    """Load a trained RUN directory as a :class:`PolicyPlanner` (needs the ``policy`` extra)."""
    import importlib

    from fasttok.errors import MissingExtraError

    try:
        package = importlib.import_module("fasttok.policy")
        Policy = getattr(package, "Policy", None)
        if Policy is None:
            Policy = importlib.import_module("fasttok.policy.policy").Policy
    except ModuleNotFoundError as exc:
        if exc.name in ("fasttok.policy.policy",):
            raise InputError("this fasttok has no deployment API yet (fasttok.policy.Policy)",
                             hint="update fasttok; `fasttok eval expert` works without it") from None
        raise MissingExtraError("policy", exc.name or "jax") from None
    policy = Policy.load(run, n_samples=n_samples, temperature=temperature, constraint_mode=constraint_mode, tables=tables)
    return PolicyPlanner(policy)
