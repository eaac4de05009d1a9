"""Chunking episodes into (N, H, d) windows that never cross episode boundaries."""

from __future__ import annotations

from typing import Callable, Iterable, Iterator

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from fasttok.typing import Actions, ActionWindows, Chunks, Normalized, RobotUnits


def episode_windows(actions: Actions, horizon_steps: int, stride: int = 1) -> ActionWindows:
    """Every full window of one episode: (T, d) → (N, H, d), N = ⌊(T − H)/stride⌋ + 1 (0 if T < H).

    Returns a read-only strided view when possible (no copy).
    """
    a = np.asarray(actions)
    t, d = a.shape
    if t < horizon_steps:
        return np.empty((0, horizon_steps, d), dtype=a.dtype)
    win = sliding_window_view(a, horizon_steps, axis=0)  # (T-H+1, d, H)
    return win[::stride].transpose(0, 2, 1)


def normalized_windows(
    actions: Actions,
    horizon_steps: int,
    stride: int,
    normalize: Callable[[RobotUnits], tuple[Normalized, int]],
) -> tuple[Chunks, int, int]:
    """Normalize one episode (T, d) and cut its windows, dropping those that hold NaN/inf.

    ``normalize`` maps (T, d) robot units → ((T, d) in [-1, 1], n_clipped)
    (e.g. ``NormStats.normalize``). Returns (windows (N, H, d), n_clipped,
    n_windows_dropped_for_nonfinite). Non-finite rows are zeroed before
    normalizing so that they neither count as clipped nor leak into a kept window.
    """
    a = np.asarray(actions, dtype=np.float64)
    finite = np.asarray(np.isfinite(a).all(axis=1))  # (T,) bool
    y, clipped = normalize(a if finite.all() else np.where(finite[:, None], a, 0.0))
    w = episode_windows(y, horizon_steps, stride)
    dropped = 0
    if not finite.all():
        bad = episode_windows(~finite[:, None], horizon_steps, stride).any(axis=(1, 2))
        dropped = int(bad.sum())
        w = w[~bad]
    return w, int(clipped), dropped


def iter_chunk_batches(
    episodes: Iterable[np.ndarray],
    horizon_steps: int,
    stride: int = 1,
    batch_chunks: int = 65536,
) -> Iterator[np.ndarray]:
    """Yield contiguous (n, H, d) batches of windows, at most ``batch_chunks`` each."""
    pending: list[np.ndarray] = []
    count = 0
    for ep in episodes:
        w = episode_windows(ep, horizon_steps, stride)
        start = 0
        while start < len(w):
            take = min(len(w) - start, batch_chunks - count)
            pending.append(w[start : start + take])
            count += take
            start += take
            if count >= batch_chunks:
                yield np.ascontiguousarray(np.concatenate(pending))
                pending, count = [], 0
    if count:
        yield np.ascontiguousarray(np.concatenate(pending))


def batched(windows: Iterable[np.ndarray], batch_chunks: int = 65536) -> Iterator[np.ndarray]:
    """Concatenate a stream of (n_i, H, d) window arrays into contiguous batches of ≥ ``batch_chunks`` (last: rest)."""
    pending: list[np.ndarray] = []
    count = 0
    for w in windows:
        if len(w):
            pending.append(w)
            count += len(w)
        if count >= batch_chunks:
            yield np.ascontiguousarray(np.concatenate(pending))
            pending, count = [], 0
    if count:
        yield np.ascontiguousarray(np.concatenate(pending))


def n_windows(length: int, horizon_steps: int, stride: int = 1) -> int:
    """Number of full windows in an episode of ``length`` steps."""
    return 0 if length < horizon_steps else (length - horizon_steps) // stride + 1
