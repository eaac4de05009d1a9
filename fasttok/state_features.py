"""Named state feature maps: what a policy sees of the robot's state vector (numpy only, no JAX).

A policy's state input is the state vector of its source, optionally extended
by a *feature map* chosen at training time (``fasttok finetune
--state-features``) and recorded in the run, so that deployment
(:class:`fasttok.policy.Policy`) applies the same map to the raw state it is
given. Every map keeps the raw state as the first ``in_dim`` features and
appends derived ones, so ``features[..., :in_dim]`` is always the input.

* ``raw``: the state as recorded (any dimension).
* ``metaworld-relative``: Meta-World's 39-D observation (hand xyz, gripper,
  two objects' xyz + quaternion, the same 18 values one control step
  earlier, goal xyz; the names :data:`METAWORLD_STATE_NAMES`, which
  ``fasttok record`` writes) plus 15 offsets in metres: object 0 − hand,
  object 1 − hand, goal − hand, goal − object 0, and the hand's displacement
  over the last control step (hand − previous hand). A scripted expert
  steers by such differences; a small policy trained on 50 episodes per task
  learns them poorly from absolute positions alone, so on layouts it has not
  seen it reaches for the wrong place (see the README's "Quality so far").
* ``auto`` (the default): ``metaworld-relative`` when the source names its
  states exactly as :data:`METAWORLD_STATE_NAMES`, else ``raw``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from fasttok.errors import InputError

_OBJ = ("x", "y", "z", "qw", "qx", "qy", "qz")
_FRAME = ["hand_x", "hand_y", "hand_z", "gripper_open"] + [f"obj{i}_{c}" for i in (0, 1) for c in _OBJ]
METAWORLD_STATE_NAMES: tuple[str, ...] = tuple(_FRAME + [f"prev_{n}" for n in _FRAME] + ["goal_x", "goal_y", "goal_z"])
"""The 39 dimensions of a Meta-World v3 observation, in order (as ``fasttok record`` names them)."""

FEATURE_CHOICES = ("auto", "raw", "metaworld-relative")

# (start of the minuend, start of the subtrahend, name stem) of each 3-D offset appended by metaworld-relative
_MW_OFFSETS = ((4, 0, "obj0_minus_hand"), (11, 0, "obj1_minus_hand"), (36, 0, "goal_minus_hand"),
               (36, 4, "goal_minus_obj0"), (0, 18, "hand_step"))
# first columns of the world-frame xyz positions: hand, objects 0 and 1, the same one step earlier, goal;
# the objects' may be absent (zeros)
_MW_OBJECTS = (4, 11, 22, 29)
_MW_POSITIONS = (0, 4, 11, 18, 22, 29, 36)


@dataclass(frozen=True)
class StateFeatures:
    """A feature map: (..., in_dim) states → (..., out_dim) features whose first in_dim are the input.

    ``in_dim`` None: any dimension (``raw``). ``positions``: the first
    column of every xyz position in the world frame (metres) among the
    input's, the ones that move together when the whole scene is translated
    on the table (training's scene shift, ``finetune --state-shift``;
    appended differences of them do not move); ``optional_positions``: those
    of them a task may leave absent, recorded as three zeros (e.g. a
    Meta-World task with one object reports the second as zeros).
    """

    name: str
    in_dim: int | None
    extra_names: tuple[str, ...]
    _extra: Callable[[np.ndarray], np.ndarray] | None = None
    positions: tuple[int, ...] = ()
    optional_positions: tuple[int, ...] = ()

    @property
    def is_raw(self) -> bool:
        return self._extra is None

    def apply(self, states: np.ndarray) -> np.ndarray:
        """(..., in_dim) float → (..., out_dim) float64 (robot units: here metres for the appended offsets)."""
        s = np.asarray(states, dtype=np.float64)
        if self._extra is None:
            return s
        if s.shape[-1] != self.in_dim:
            raise InputError(f"state features '{self.name}' take {self.in_dim}-dimensional states, got {s.shape[-1]}",
                             hint="train with --state-features raw for another state layout")
        return np.concatenate([s, self._extra(s)], axis=-1)

    def positions_present(self, states: np.ndarray) -> np.ndarray:
        """(..., k) bool for (..., in_dim or more) states: per entry of ``positions``, whether it is there
        (an optional position whose three coordinates are all exactly zero is absent)."""
        s = np.asarray(states)
        present = np.ones(s.shape[:-1] + (len(self.positions),), dtype=bool)
        for j, c in enumerate(self.positions):
            if c in self.optional_positions:
                present[..., j] = np.any(s[..., c : c + 3] != 0, axis=-1)
        return present

    def names(self, in_names: Sequence[str]) -> list[str]:
        """Names of the output dimensions: the input's, then the appended ones."""
        return list(in_names) + list(self.extra_names)


def _mw_extra(s: np.ndarray) -> np.ndarray:
    return np.concatenate([s[..., a : a + 3] - s[..., b : b + 3] for a, b, _ in _MW_OFFSETS], axis=-1)


RAW = StateFeatures("raw", None, ())
METAWORLD_RELATIVE = StateFeatures(
    "metaworld-relative", len(METAWORLD_STATE_NAMES),
    tuple(f"{stem}_{c}" for _, _, stem in _MW_OFFSETS for c in "xyz"), _mw_extra,
    positions=_MW_POSITIONS, optional_positions=_MW_OBJECTS,
)
_BY_NAME = {f.name: f for f in (RAW, METAWORLD_RELATIVE)}


def check_choice(name: str) -> str:
    """``name`` if it is one of :data:`FEATURE_CHOICES`, else a one-line error naming them."""
    if name not in FEATURE_CHOICES:
        raise InputError(f"unknown state features '{name}'", hint=f"use one of {', '.join(FEATURE_CHOICES)}")
    return name


def state_features(name: str) -> StateFeatures:
    """The feature map called ``name`` (``raw`` or ``metaworld-relative``; ``auto`` is resolved by :func:`resolve_state_features`)."""
    if check_choice(name) == "auto":
        raise InputError("state features 'auto' name no map until resolved for a source",
                         hint="resolve it with resolve_state_features(name, state_names, state_dim)")
    return _BY_NAME[name]


def resolve_state_features(name: str, state_names: Sequence[str] | None, state_dim: int | None) -> StateFeatures:
    """``name`` made concrete for a source whose states are named ``state_names`` (None: unnamed) of ``state_dim``.

    ``auto`` → ``metaworld-relative`` for states named exactly as
    :data:`METAWORLD_STATE_NAMES`, else ``raw``. An explicit map that does
    not fit the source's dimension is refused in one line.
    """
    if name == "auto":
        names = tuple(state_names) if state_names is not None else None
        return METAWORLD_RELATIVE if names == METAWORLD_STATE_NAMES else RAW
    f = state_features(name)
    if f.in_dim is not None and state_dim is not None and int(state_dim) != f.in_dim:
        raise InputError(f"--state-features {name} needs {f.in_dim}-dimensional states; the source has {state_dim}",
                         hint="use --state-features raw (or auto)")
    return f
