"""A fake simulator and a deterministic fake planner for the protocol tests (no MuJoCo).

FakePlanner's inference k returns rows ``[k, i, 0, grip]`` (i = position in
its chunk), so an executed action names the inference and the index it came
from; its latencies (ms) come from a fixed list: the fake clock.
"""

from __future__ import annotations

import numpy as np

from fasttok.sim.env import noop_action
from fasttok.sim.planners import Plan

NOOP = (-1, -1)


class FakeSim:
    def __init__(self, max_steps: int, success_at: int | None = None) -> None:
        self.max_steps = max_steps
        self.success_at = success_at
        self.t = 0
        self.obs = np.zeros(3)
        self.executed: list[tuple[int, int]] = []
        self.last_action = None

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        self.executed.append(NOOP if a[0] == 0 and a[1] == 0 and a[2] == 0 else (int(a[0]) - 1, int(a[1])))
        self.last_action = a
        self.t += 1
        self.obs = np.array([self.t, 0.0, 0.0])
        return self.obs, self.success_at is not None and self.t >= self.success_at

    def noop(self):
        return noop_action(self.last_action)


class FakePlanner:
    supports_prefix = True

    def __init__(self, m: int, first_steps: int | None = None, latencies_ms=(0.0,), valid=None) -> None:
        self.horizon_steps = m
        self.first_steps = first_steps if first_steps is not None else 2 * m
        self.latencies = list(latencies_ms)
        self.valid = valid  # None: all valid; else a list of bools per inference
        self.calls: list[tuple[int, list[tuple[int, int]] | None]] = []  # (obs tick, prefix as (k, i))

    def start_episode(self, sim) -> None:
        pass

    def plan(self, obs, task, prefix):
        k = len(self.calls)
        self.calls.append((int(obs[0]), None if prefix is None else [(int(r[0]) - 1, int(r[1])) for r in prefix]))
        n = self.first_steps if prefix is None else self.horizon_steps
        # k + 1 in column 0 so no real action is all-zero xyz (the fake no-op test)
        rows = np.array([[k + 1, i, 0.5, 1.0] for i in range(n)], dtype=np.float64)
        ok = True if self.valid is None else bool(self.valid[k % len(self.valid)])
        return Plan(rows, ok, float(self.latencies[k % len(self.latencies)]), 10 + k)
