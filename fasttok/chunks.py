"""Chunking episodes into (N, H, d) windows that never cross episode boundaries."""

from __future__ import annotations

from typing import Iterable, Iterator

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view


def episode_windows(actions: np.ndarray, horizon_steps: int, stride: int = 1) -> np.ndarray:
    """Every full window of one episode: (T, d) → (N, H, d), N = ⌊(T − H)/stride⌋ + 1 (0 if T < H).

    Returns a read-only strided view when possible (no copy).
    """
    a = np.asarray(actions)
    t, d = a.shape
    if t < horizon_steps:
        return np.empty((0, horizon_steps, d), dtype=a.dtype)
    win = sliding_window_view(a, horizon_steps, axis=0)  # (T-H+1, d, H)
    return win[::stride].transpose(0, 2, 1)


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


def n_windows(length: int, horizon_steps: int, stride: int = 1) -> int:
    """Number of full windows in an episode of ``length`` steps."""
    return 0 if length < horizon_steps else (length - horizon_steps) // stride + 1
