"""Meta-World v3 tasks (goal-observable, MuJoCo) with one seeded, reproducible layout per episode.

Units: one control step is ``dt`` = 0.0125 s (80 Hz, frame_skip 5 of MuJoCo's
2.5 ms); an action is (dx, dy, dz, gripper) in [-1, 1] (xyz: mocap deltas of
1 cm per unit; gripper: a position target, -1 open, +1 closed); an
observation is the 39-d goal-observable state (hand xyz, gripper opening,
two objects' position + quaternion, the previous step's copy of those 18,
goal xyz).

A raw Meta-World env freezes one random layout; :class:`SimTask` unfreezes it
(``_freeze_rand_vec = False``, ``seeded_rand_vec = True``) and seeds the
env's generator before each reset, so seed s always gives the same layout.
The env is built once per task and reset per episode. The episode limit
(default 500 steps) is kept here, not in the raw env, so planning rollouts in
a copy of the state never hit Meta-World's own limit.

The no-op for this robot is zero xyz delta with the last gripper command held:
the gripper is position-controlled, so a gripper command of 0 would half-close
the fingers and can drop a held object.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from fasttok.errors import InputError, require_extra
from fasttok.state_features import METAWORLD_STATE_NAMES

MT10 = (
    "reach-v3", "push-v3", "pick-place-v3", "door-open-v3", "drawer-open-v3",
    "drawer-close-v3", "button-press-topdown-v3", "peg-insert-side-v3", "window-open-v3", "window-close-v3",
)
INSTRUCTIONS: dict[str, str] = {
    "assembly-v3": "pick up the nut and place it onto the peg",
    "basketball-v3": "pick up the ball and dunk it into the basket",
    "bin-picking-v3": "pick up the puck and place it into the other bin",
    "box-close-v3": "pick up the lid and close the box",
    "button-press-topdown-v3": "press the button from the top",
    "button-press-topdown-wall-v3": "press the button behind the wall from the top",
    "button-press-v3": "press the button from the front",
    "button-press-wall-v3": "press the button behind the wall",
    "coffee-button-v3": "press the button on the coffee machine",
    "coffee-pull-v3": "pull the mug away from the coffee machine",
    "coffee-push-v3": "push the mug under the coffee machine",
    "dial-turn-v3": "rotate the dial",
    "disassemble-v3": "pick the nut off the peg",
    "door-close-v3": "close the door",
    "door-lock-v3": "turn the lock of the door",
    "door-open-v3": "open the door",
    "door-unlock-v3": "unlock the door",
    "hand-insert-v3": "insert the gripper into the hole",
    "drawer-close-v3": "push the drawer closed",
    "drawer-open-v3": "pull the drawer open",
    "faucet-open-v3": "rotate the faucet handle to open it",
    "faucet-close-v3": "rotate the faucet handle to close it",
    "hammer-v3": "hammer the nail into the wall",
    "handle-press-side-v3": "press the handle down from the side",
    "handle-press-v3": "press the handle down",
    "handle-pull-side-v3": "pull the handle up from the side",
    "handle-pull-v3": "pull the handle up",
    "lever-pull-v3": "pull the lever up",
    "pick-place-wall-v3": "pick up the puck and place it at the goal behind the wall",
    "pick-out-of-hole-v3": "pick the puck out of the hole",
    "pick-place-v3": "pick up the puck and place it at the goal",
    "plate-slide-v3": "slide the plate into the cabinet",
    "plate-slide-side-v3": "slide the plate into the cabinet from the side",
    "plate-slide-back-v3": "slide the plate out of the cabinet",
    "plate-slide-back-side-v3": "slide the plate out of the cabinet sideways",
    "peg-insert-side-v3": "insert the peg into the hole from the side",
    "peg-unplug-side-v3": "unplug the peg sideways",
    "soccer-v3": "kick the ball into the goal",
    "stick-push-v3": "grasp the stick and push the box with it",
    "stick-pull-v3": "grasp the stick and pull the box with it",
    "push-v3": "push the puck to the goal",
    "push-wall-v3": "push the puck past the wall to the goal",
    "push-back-v3": "push the puck back to the goal",
    "reach-v3": "reach the goal position",
    "reach-wall-v3": "reach the goal position behind the wall",
    "shelf-place-v3": "pick up the puck and place it onto the shelf",
    "sweep-into-v3": "sweep the puck into the hole",
    "sweep-v3": "sweep the puck off the table",
    "window-open-v3": "push the window open",
    "window-close-v3": "push the window closed",
}
ALL_TASKS = tuple(INSTRUCTIONS)
SUITES = {"mt10": MT10, "mt50": ALL_TASKS, "all": ALL_TASKS}
MAX_STEPS = 500
SIM_FPS = 80.0
"""Meta-World's control rate (Hz): 1 / env.dt with MuJoCo's timestep and frame_skip 5 (the env reports its own)."""
ACTION_NAMES = ("dx", "dy", "dz", "gripper")
STATE_NAMES = METAWORLD_STATE_NAMES
OPEN_GRIPPER = -1.0
"""The gripper command Meta-World's reset leaves the fingers at (open)."""
# scalar bookkeeping some v3 envs update inside step(); restored with the physics state
_PY_STATE = ("curr_path_length", "_did_see_sim_exception", "pickCompleted", "placeCompleted", "reachCompleted")
_PY_ARRAYS = ("_prev_obs", "_last_stable_obs", "_target_to_obj_init")


def tasks_for_instructions(texts: Sequence[str | None]) -> list[str]:
    """The v3 task names of training instructions: each text that is a task's instruction (as ``fasttok record``
    writes it) or a task's name (``--task-text name``); texts that name no Meta-World task are left out."""
    by_text = {text: name for name, text in INSTRUCTIONS.items()}
    out: list[str] = []
    for text in texts:
        key = (text or "").strip().lower()
        name = by_text.get(key, _v3_name(key))
        if name in INSTRUCTIONS and name not in out:
            out.append(name)
    return out


def _v3_name(key: str) -> str:
    """``pick-place`` or ``pick-place-v3`` → ``pick-place-v3`` (lower-case input; not checked against the tasks)."""
    return key if key.endswith("-v3") else f"{key}-v3"


def resolve_tasks(spec: str | Sequence[str]) -> list[str]:
    """``mt10`` / ``mt50`` or names (``pick-place`` or ``pick-place-v3``, comma-separated) → v3 task names.

    Unknown names raise an :class:`InputError` naming the closest ones.
    """
    items = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec) if s and s.strip()]
    if not items:
        raise InputError("no task given", hint="use --tasks mt10 or e.g. --tasks reach-v3,push-v3")
    out: list[str] = []
    for item in items:
        key = item.lower()
        if key in SUITES:
            out.extend(t for t in SUITES[key] if t not in out)
            continue
        name = _v3_name(key)
        if name not in INSTRUCTIONS:
            import difflib

            near = difflib.get_close_matches(name, ALL_TASKS, n=3, cutoff=0.5)
            raise InputError(
                f"unknown Meta-World task '{item}'",
                hint=(f"did you mean {', '.join(near)}? " if near else "") + "use mt10, mt50 or v3 names such as reach-v3",
            )
        if name not in out:
            out.append(name)
    return out


def noop_action(last_action: np.ndarray | None) -> np.ndarray:
    """(4,) zero xyz delta with the last gripper command held (open before any action)."""
    grip = OPEN_GRIPPER if last_action is None else float(last_action[-1])
    return np.array([0.0, 0.0, 0.0, grip])


@dataclass
class Snapshot:
    """A copy of a :class:`SimTask`'s state (MuJoCo integration state + the env's step bookkeeping)."""

    physics: np.ndarray
    py: dict[str, Any]
    obs: np.ndarray
    t: int
    last_action: np.ndarray | None


class SimTask:
    """One Meta-World v3 task, built once; :meth:`reset` gives the layout of a seed.

    ``obs`` is the current (39,) observation, ``t`` the steps taken this
    episode, ``max_steps`` the episode limit (steps), ``dt`` the control
    period (s).
    """

    def __init__(self, name: str, max_steps: int = MAX_STEPS) -> None:
        [name] = resolve_tasks(name)
        require_extra("sim", "metaworld")
        import mujoco
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE as ENVS

        if max_steps < 1:
            raise InputError(f"the episode limit must be ≥ 1 step, got {max_steps}")
        self._mj = mujoco
        self.name = name
        self.instruction = INSTRUCTIONS[name]
        self.max_steps = int(max_steps)
        self.env = ENVS[f"{name}-goal-observable"]()
        self.env.max_path_length = 1 << 30  # the limit is ours (planning rollouts step past it)
        self.env._freeze_rand_vec = False
        self.env.seeded_rand_vec = True
        self.dt = float(self.env.dt)
        self.fps = 1.0 / self.dt
        self._state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self._state_size = mujoco.mj_stateSize(self.env.model, self._state_spec)
        self.obs: np.ndarray = np.zeros(39)
        self.t = 0
        self.seed: int | None = None
        self.last_action: np.ndarray | None = None

    # ------------------------------------------------------------ episode

    def reset(self, seed: int) -> np.ndarray:
        """Start an episode on the layout of ``seed``; returns the (39,) observation."""
        self.env.seed(int(seed))
        obs, _ = self.env.reset()
        self.obs = np.asarray(obs, dtype=np.float64)
        self.t = 0
        self.seed = int(seed)
        self.last_action = None
        return self.obs

    def step(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        """Apply one (4,) action for one control step (clipped to [-1, 1]); returns (obs, success)."""
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        obs, _reward, _term, _trunc, info = self.env.step(a)
        self.obs = obs
        self.t += 1
        self.last_action = a
        return obs, bool(info.get("success", 0.0))

    @property
    def done_steps(self) -> bool:
        """True when the episode limit is reached."""
        return self.t >= self.max_steps

    def noop(self) -> np.ndarray:
        """The (4,) no-op: zero xyz delta, last gripper command held."""
        return noop_action(self.last_action)

    # ------------------------------------------------------------ state copies

    def snapshot(self) -> Snapshot:
        """Copy the full simulator state (for planning rollouts and exact replays)."""
        env = self.env
        buf = np.empty(self._state_size)
        self._mj.mj_getState(env.model, env.data, buf, self._state_spec)
        py: dict[str, Any] = {k: getattr(env, k) for k in _PY_STATE if hasattr(env, k)}
        for k in _PY_ARRAYS:
            v = getattr(env, k, None)
            if v is not None:
                py[k] = np.array(v, copy=True)
        return Snapshot(buf, py, self.obs.copy(), self.t, None if self.last_action is None else self.last_action.copy())

    def restore(self, snap: Snapshot) -> None:
        """Put the simulator back into ``snap`` exactly (the next step is bit-identical to one without the detour).

        Derived quantities (body positions, contacts) are left as the last
        step computed them until the next :meth:`step`; no ``mj_forward`` here,
        because it perturbs the following step at the 1e-15 level.
        """
        env = self.env
        self._mj.mj_setState(env.model, env.data, snap.physics, self._state_spec)
        for k, v in snap.py.items():
            setattr(env, k, v.copy() if isinstance(v, np.ndarray) else v)
        self.obs = snap.obs.copy()
        self.t = snap.t
        self.last_action = None if snap.last_action is None else snap.last_action.copy()

    # ------------------------------------------------------------ events and perturbations

    def hand_pos(self) -> np.ndarray:
        return self.obs[0:3].copy()

    def object_pos(self) -> np.ndarray:
        return self.obs[4:7].copy()

    def goal_pos(self) -> np.ndarray:
        return np.asarray(self.env._target_pos, dtype=np.float64).copy()

    def move_goal(self, offset_m: np.ndarray) -> np.ndarray:
        """Move the goal by ``offset_m`` (3,) metres, kept inside the task's goal space; returns the new goal.

        The observation's goal entries follow from the next step on.
        """
        env = self.env
        new = self.goal_pos() + np.asarray(offset_m, dtype=np.float64)
        space = getattr(env, "goal_space", None)
        if space is not None and np.shape(space.low) == (3,):
            new = np.clip(new, space.low, space.high)
        env._target_pos = new
        for site in env._target_site_config:
            env._set_pos_site(*site)
        self.obs = self.obs.copy()
        self.obs[-3:] = new
        return new

    def close(self) -> None:
        self.env.close()
