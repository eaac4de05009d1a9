"""Meta-World's scripted experts (``metaworld.policies``) as actions and as chunk planners.

An expert maps the (39,) observation to a (4,) action; raw expert actions
reach ~25 in xyz (the env clips to [-1, 1]), so :meth:`Expert.act` returns
the clipped action, the one a policy should learn and the one executed.

:meth:`Expert.plan` makes a chunk the way a chunking policy would: it copies
the simulator state, executes the given prefix (the actions already queued),
then rolls the expert forward ``n`` steps and returns those ``n`` actions,
and puts the simulator back exactly. All lengths are in control steps.
"""

from __future__ import annotations

import warnings

import numpy as np

from fasttok.errors import InputError, require_extra
from fasttok.sim.env import SimTask

_GAIN_WARNING = r"Constant\(s\) may be too high"
"""metaworld.policies.move() warns on most steps that its gains exceed [-1, 1]; the env clips (so do we)."""


class Expert:
    """The scripted expert of one task."""

    def __init__(self, task: str) -> None:
        require_extra("sim", "metaworld")
        from metaworld.policies import ENV_POLICY_MAP

        if task not in ENV_POLICY_MAP:
            raise InputError(f"Meta-World has no scripted expert for '{task}'")
        self.task = task
        self.policy = ENV_POLICY_MAP[task]()

    def act(self, obs: np.ndarray) -> np.ndarray:
        """(4,) clipped expert action for the (39,) observation."""
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=_GAIN_WARNING, category=UserWarning)
            raw = self.policy.get_action(obs)
        return np.clip(np.asarray(raw, dtype=np.float64), -1.0, 1.0)

    def plan(self, sim: SimTask, n: int, prefix: np.ndarray | None = None) -> np.ndarray:
        """(n, 4) expert actions from the state after ``prefix`` ((k, 4) or None), rolled out in a copy.

        The simulator (``sim``) is left exactly as it was.
        """
        snap = sim.snapshot()
        try:
            obs = sim.obs
            if prefix is not None:
                for a in prefix:
                    obs, _ = sim.step(a)
            out = np.empty((int(n), 4))
            for i in range(int(n)):
                a = self.act(obs)
                out[i] = a
                if i + 1 < n:
                    obs, _ = sim.step(a)
            return out
        finally:
            sim.restore(snap)
