"""Synthetic action data for tests and benchmarks (one generator; every array float64).

Chunks are ``(n, h, d)`` windows of ``h`` control steps in normalized units
(clipped to [-1, 1]); episodes are ``(T, d)`` arrays of ``T`` control steps in
robot units (not normalized). Every function draws only from the given
``rng``, in a fixed order, so a seed gives the same arrays on every run.
"""

from __future__ import annotations

import numpy as np

from fasttok.typing import Actions, Chunks


def walk_chunks(rng: np.random.Generator, n: int, h: int, d: int, step: float = 0.1) -> Chunks:
    """(n, h, d) random walks from a uniform start in [-0.8, 0.8], clipped to [-1, 1] (Meta-World-like).

    ``step``: std of one step's increment (normalized units).
    """
    start = rng.uniform(-0.8, 0.8, size=(n, 1, d))
    walk = np.cumsum(rng.normal(0, step, size=(n, h, d)), axis=1)
    return np.clip(start + walk, -1.0, 1.0)


def sine_chunks(rng: np.random.Generator, n: int, h: int, d: int, noise: float = 0.05) -> Chunks:
    """(n, h, d) sines (0.2-2 periods per chunk, amplitude 0.1-0.9) plus ``noise`` std, clipped to [-1, 1]."""
    t = np.linspace(0.0, 1.0, h)[None, :, None]
    freq = rng.uniform(0.2, 2.0, (n, 1, d))
    phase = rng.uniform(0, 2 * np.pi, (n, 1, d))
    amp = rng.uniform(0.1, 0.9, (n, 1, d))
    x = amp * np.sin(2 * np.pi * freq * t + phase) + noise * rng.standard_normal((n, h, d))
    return np.clip(x, -1.0, 1.0)


def sine_episodes(rng: np.random.Generator, n: int, d: int, lo: int = 60, hi: int = 200) -> list[Actions]:
    """n episodes (T_i, d), T_i in [lo, hi) steps: sines (0.01-0.08 cycles per step, amplitude 0.2-3) plus noise."""
    eps = []
    for _ in range(n):
        t = np.arange(rng.integers(lo, hi))[:, None]
        freq = rng.uniform(0.01, 0.08, size=(1, d))
        amp = rng.uniform(0.2, 3.0, size=(1, d))
        eps.append(amp * np.sin(2 * np.pi * freq * t + rng.uniform(0, 6, size=(1, d))) + rng.normal(0, 0.02, (len(t), d)))
    return eps


def scaled_sine_episodes(rng: np.random.Generator, n: int, length: int, d: int, noise: float = 0.05) -> list[Actions]:
    """n episodes (length, d): one :func:`sine_chunks` chunk each, times 3 plus 0.5 (robot units)."""
    return [3.0 * sine_chunks(rng, 1, length, d, noise)[0] + 0.5 for _ in range(n)]


def walk_episode(rng: np.random.Generator, t: int, d: int, step: float = 0.05) -> Actions:
    """(t, d) random walk from 0: the cumulative sum of N(0, ``step``) increments (robot units)."""
    return np.cumsum(rng.normal(0, step, (t, d)), axis=0)
