"""Training-time augmentation of the normalized states (numpy only): Gaussian state noise and the scene shift.

Both act on a batch's (n, S) float32 normalized states, drawn per example
from the batch's generator, and never on the stored training data.

* State noise (``--state-noise`` σ, normalized units): N(0, σ²) on every
  dimension that varies in the training states.
* Scene shift (``--state-shift`` s, metres): the whole scene translated on
  the table by one δ ~ U(−s, s)² per example. Every world-frame position the
  feature map declares (:attr:`fasttok.state_features.StateFeatures.positions`:
  for Meta-World the hand, both objects, their values one step earlier and
  the goal) moves by the same δ in x and y; heights, gripper, orientations
  and the appended differences (object − hand, …) stay as they are, so the
  label, the expert's action, is still the right one. What it teaches: act
  on where things are relative to each other, not on where the recorded
  layouts happened to put them; from 50 episodes per task a small policy
  otherwise keys on absolute positions and misplaces the hand on layouts it
  has not seen. Absent positions (an optional position recorded as zeros)
  stay zero.
"""

from __future__ import annotations

import numpy as np


def noisy_states(states: np.ndarray, varying: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """(n, S) float32: ``states`` plus N(0, σ²) where ``varying`` (S,) bool (normalized units)."""
    noise = rng.normal(0.0, sigma, size=states.shape) * varying
    return (states + noise).astype(np.float32)


def shifted_states(states: np.ndarray, present: np.ndarray, positions: np.ndarray, slope: np.ndarray,
                   max_shift: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The scene shift of a batch: (shifted (n, S) float32, δ (n, 2) metres).

    ``states`` (n, S) normalized; ``present`` (n, k) bool, per example and
    position whether it is there; ``positions`` (k,) int, the column of each
    position's x (its y is the next column); ``slope`` (S,) normalized units
    per metre (:meth:`fasttok.normstats.NormStats.slope`); ``max_shift`` s in
    metres. Shifted values are clipped to [−1, 1], as normalization clips.
    """
    n = states.shape[0]
    delta = rng.uniform(-max_shift, max_shift, size=(n, 2))
    out = np.array(states, dtype=np.float64)
    for axis in (0, 1):
        cols = np.asarray(positions, dtype=np.int64) + axis  # (k,)
        moved = np.clip(out[:, cols] + delta[:, axis : axis + 1] * slope[cols], -1.0, 1.0)
        out[:, cols] = np.where(present, moved, out[:, cols])
    return out.astype(np.float32), delta
