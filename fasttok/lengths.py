"""The one measuring pass: episodes → normalized windows → encode → token-length histogram.

Shared by :func:`fasttok.stats.token_stats` (which also decodes each batch to
measure the reconstruction error) and
:func:`fasttok.constraints.coverage.token_lengths` (which also sums each
encoding's C_v). Both add their own work through ``on_batch``; the windowing,
the NaN/inf drop, the clip counts and the histogram are this module's.

Lengths are in tokens; horizons in steps. The coverage rule, one for both
callers: the share of chunks within B is ``#{chunks with ≤ B tokens} / n``,
and the smallest B covering a share p is the inverted-CDF quantile: the
smallest L such that at least ``ceil(p·n)`` chunks (at least 1) have ≤ L tokens.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator

import numpy as np

from fasttok.chunks import normalized_windows
from fasttok.errors import InputError

SUMMARY_KEYS = ("mean", "std", "min", "p50", "p90", "p95", "p99", "max")


class LengthHistogram(Mapping):
    """Chunks per token length: ``hist[L]`` = chunks encoded in exactly L tokens (lengths with a count only).

    A read-only mapping ``{L: count}`` over the lengths that occur (so it
    compares equal to such a dict); :attr:`counts` is the dense (max L + 1,)
    int64 bincount.
    """

    def __init__(self, counts: np.ndarray | None = None) -> None:
        self.counts = np.zeros(1, dtype=np.int64) if counts is None else np.asarray(counts, dtype=np.int64).copy()

    def add(self, lengths: np.ndarray) -> None:
        """Count one batch of lengths ((n,) int)."""
        if lengths.size == 0:
            return
        top = int(lengths.max()) + 1
        if top > self.counts.size:
            self.counts = np.pad(self.counts, (0, top - self.counts.size))
        self.counts += np.bincount(lengths, minlength=self.counts.size)

    @property
    def n_chunks(self) -> int:
        return int(self.counts.sum())

    def __getitem__(self, length: int) -> int:
        if not isinstance(length, (int, np.integer)) or not 0 <= length < self.counts.size or not self.counts[length]:
            raise KeyError(length)
        return int(self.counts[length])

    def __iter__(self) -> Iterator[int]:
        return (int(k) for k in np.flatnonzero(self.counts))

    def __len__(self) -> int:
        return int(np.count_nonzero(self.counts))

    def __repr__(self) -> str:
        return f"LengthHistogram({dict(self.items())})"

    def share_within(self, B: int) -> float:
        """Share of chunks whose encoding has ≤ ``B`` tokens (NaN without chunks)."""
        n = self.n_chunks
        if n == 0:
            return float("nan")
        return float(self.counts[: max(0, int(B)) + 1].sum() / n)

    def smallest_B(self, p: float) -> int:
        """Smallest B covering at least a share ``p`` in (0, 1] of the chunks (the inverted-CDF quantile)."""
        if not 0.0 < p <= 1.0:
            raise InputError(f"--auto-B needs a coverage in (0, 1], got {p}")
        n = self.n_chunks
        if n == 0:
            raise InputError("no chunks to measure coverage on", hint="check the horizon against the episode lengths")
        need = max(1, math.ceil(p * n - 1e-9))
        return int(np.searchsorted(np.cumsum(self.counts), need, side="left"))

    def max_length(self) -> int | None:
        nz = np.flatnonzero(self.counts)
        return int(nz[-1]) if nz.size else None

    def summary(self, coverages: Iterable[float]) -> tuple[dict[str, float], dict[str, int | None]]:
        """(mean/std/min/p50/p90/p95/p99/max in tokens, {str(p): smallest B for p} per coverage); NaN/None when empty."""
        coverages = tuple(coverages)
        n = self.n_chunks
        if n == 0:
            return {k: float("nan") for k in SUMMARY_KEYS}, {str(c): None for c in coverages}
        lengths = np.arange(self.counts.size)
        mean = float((self.counts * lengths).sum() / n)
        std = float(np.sqrt((self.counts * (lengths - mean) ** 2).sum() / n))
        nz = np.flatnonzero(self.counts)
        summary = {
            "mean": mean, "std": std, "min": int(nz[0]),
            "p50": self.smallest_B(0.50), "p90": self.smallest_B(0.90),
            "p95": self.smallest_B(0.95), "p99": self.smallest_B(0.99),
            "max": int(nz[-1]),
        }
        return summary, {str(c): self.smallest_B(c) for c in coverages}


@dataclass
class LengthPass:
    """What one measuring pass counted. Steps × dims for ``n_values``; chunks for the rest."""

    histogram: LengthHistogram = field(default_factory=LengthHistogram)
    action_dim: int | None = None
    n_episodes: int = 0
    n_short_episodes: int = 0
    n_values: int = 0
    """action values normalized (steps × dims of the episodes long enough for a chunk)."""
    normalization_clipped: int = 0
    nonfinite_chunks_dropped: int = 0
    clamped_coefficients: int = 0

    @property
    def n_chunks(self) -> int:
        return self.histogram.n_chunks


def measure_lengths(
    tok,
    episodes: Iterable[np.ndarray],
    horizon_steps: int,
    normalize: Callable[[np.ndarray], tuple[np.ndarray, int]],
    *,
    stride: int = 1,
    batch_chunks: int = 32768,
    on_batch: Callable[[np.ndarray, list[list[int]], np.ndarray], None] | None = None,
    on_episode: Callable[[int], None] | None = None,
) -> LengthPass:
    """Encode every full window of ``horizon_steps`` steps (at ``stride``) of every episode; count token lengths.

    ``episodes`` yields (T_i, d) arrays in robot units; ``normalize`` maps
    them to [-1, 1] (``NormStats.normalize``). Windows never cross episodes;
    windows holding NaN/inf are dropped (counted); episodes shorter than the
    horizon are counted and skipped. ``on_batch(x, ids, lengths)`` sees each
    encoded batch: x (n, H, d) normalized chunks, their ids and lengths (n,).
    ``on_episode(n_steps)`` is called after each episode (progress bars).
    """
    if stride < 1:
        raise InputError(f"--stride must be ≥ 1, got {stride}")
    h = int(horizon_steps)
    out = LengthPass()
    pending: list[np.ndarray] = []
    pending_n = 0

    def flush() -> None:
        nonlocal pending, pending_n
        if not pending_n:
            return
        x = np.ascontiguousarray(np.concatenate(pending))
        pending, pending_n = [], 0
        ids, report = tok.encode_with_report(x)
        out.clamped_coefficients += report.clamped
        lengths = np.fromiter((len(s) for s in ids), dtype=np.int64, count=len(ids))
        out.histogram.add(lengths)
        if on_batch is not None:
            on_batch(x, ids, lengths)

    for ep in episodes:
        a = np.asarray(ep, dtype=np.float64)
        if a.ndim != 2:
            raise InputError(f"an episode has shape {a.shape}, expected (T, d)")
        if out.action_dim is None:
            out.action_dim = a.shape[1]
        elif a.shape[1] != out.action_dim:
            raise InputError(f"episodes have varying action dimension ({out.action_dim} and {a.shape[1]})")
        out.n_episodes += 1
        if on_episode:
            on_episode(len(a))
        if len(a) < h:
            out.n_short_episodes += 1
            continue
        w, clipped, dropped = normalized_windows(a, h, stride, normalize)
        out.normalization_clipped += clipped
        out.n_values += a.size
        out.nonfinite_chunks_dropped += dropped
        if len(w):
            pending.append(w)
            pending_n += len(w)
        if pending_n >= batch_chunks:
            flush()
    flush()
    return out
