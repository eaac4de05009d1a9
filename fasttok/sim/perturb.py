"""A once-per-episode goal perturbation triggered by a task event, not a fixed step.

A fixed-time perturbation is confounded by task progress (a fast protocol is
further along at step 40 than a slow one), so the trigger is an event of the
task itself:

``lifted``
    the object is at least 2 cm above where it started (pick tasks; on tasks
    without lifting it never fires and the row says ``perturbed_at`` None);
``progress[:X]``
    the tracked point (the object; the hand on reach tasks) has covered the
    share X (default 0.5) of its initial distance to the goal;
``path[:X]``
    the tracked point has come a share X (default 0.5) along the path the
    scripted expert takes on this layout (rolled out once per episode in a
    copy of the simulator; progress = arc length up to the nearest point of
    that path, so it is spatial, not a step count).

When it fires, the goal moves once by ``distance_m`` (default 8 cm),
horizontally, away from the tracked point: along the tracked-point → goal
direction turned by a seeded angle in [−60°, 60°] (so the remaining path
grows and the plan in flight is wrong), kept inside the task's goal space.
The angle depends only on the layout seed, so every protocol sees the same
kind of perturbation on the same layout. Meaningful where success is measured
against the goal position (reach, push, pick-place and their variants).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fasttok.errors import InputError

EVENTS = ("lifted", "progress", "path")
LIFT_M = 0.02


@dataclass(frozen=True)
class PerturbSpec:
    event: str
    fraction: float = 0.5
    distance_m: float = 0.08

    @classmethod
    def parse(cls, text: str) -> "PerturbSpec":
        """``lifted``, ``progress`` or ``progress:0.3``."""
        name, _, arg = str(text).strip().lower().partition(":")
        if name not in EVENTS:
            raise InputError(f"unknown --perturb event '{text}'", hint="use lifted, progress[:0.3] or path[:0.5]")
        if name == "lifted":
            if arg:
                raise InputError(f"--perturb lifted takes no value, got '{text}'")
            return cls("lifted")
        try:
            frac = float(arg) if arg else 0.5
        except ValueError:
            raise InputError(f"cannot read the share in --perturb '{text}'", hint=f"write e.g. {name}:0.3") from None
        if not 0.0 < frac < 1.0:
            raise InputError(f"--perturb {name} share must be in (0, 1), got {frac}")
        return cls(name, frac)

    def describe(self) -> str:
        what = {"lifted": "object lifted 2 cm", "progress": f"{self.fraction:.0%} of the way to the goal",
                "path": f"{self.fraction:.0%} along the expert's path"}[self.event]
        return f"goal moved {self.distance_m * 100:g} cm once, when {what}"


class Perturber:
    """``after_step`` callback for :func:`fasttok.sim.protocols.run_episode` (call once per episode, after reset)."""

    def __init__(self, spec: PerturbSpec, sim, seed: int) -> None:
        self.spec = spec
        self.hand = sim.name.startswith("reach")
        self.start = self._tracked(sim)
        self.start_dist = float(np.linalg.norm(self.start - sim.goal_pos()))
        self.angle = float(np.random.default_rng([int(seed), 0x9E27]).uniform(-np.pi / 3, np.pi / 3))
        self.fired = False
        self.path: np.ndarray | None = None
        if spec.event == "path":
            self.path, self.arc = self._expert_path(sim)

    def _expert_path(self, sim) -> tuple[np.ndarray, np.ndarray]:
        """(points (n, 3), cumulative arc length (n,) in m) of the tracked point under the expert, from now."""
        from fasttok.sim.experts import Expert

        expert = Expert(sim.name)
        snap = sim.snapshot()
        points = [self._tracked(sim)]
        try:
            while sim.t < sim.max_steps:
                _, ok = sim.step(expert.act(sim.obs))
                points.append(self._tracked(sim))
                if ok:
                    break
        finally:
            sim.restore(snap)
        pts = np.asarray(points)
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        return pts, arc

    def _tracked(self, sim) -> np.ndarray:
        return sim.hand_pos() if self.hand else sim.object_pos()

    def __call__(self, t: int, sim) -> bool:
        if self.fired:
            return False
        p = self._tracked(sim)
        if self.spec.event == "lifted":
            hit = not self.hand and p[2] >= self.start[2] + LIFT_M
        elif self.spec.event == "path":
            assert self.path is not None
            k = int(np.argmin(np.linalg.norm(self.path - p, axis=1)))
            hit = self.arc[-1] > 0 and self.arc[k] >= self.spec.fraction * self.arc[-1]
        else:
            dist = float(np.linalg.norm(p - sim.goal_pos()))
            hit = self.start_dist > 0 and dist <= (1.0 - self.spec.fraction) * self.start_dist
        if hit:
            away = sim.goal_pos()[:2] - p[:2]
            base = float(np.arctan2(away[1], away[0])) if np.linalg.norm(away) > 1e-9 else 0.0
            a = base + self.angle
            sim.move_goal(self.spec.distance_m * np.array([np.cos(a), np.sin(a), 0.0]))
            self.fired = True
        return hit
