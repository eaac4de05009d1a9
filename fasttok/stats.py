"""Token-length and reconstruction statistics of a tokenizer on real episodes.

The pipeline, streamed in batches of chunks (bounded memory):

episodes (T_i, d) in robot units → normalize (clip to [-1, 1], counted) →
every full window of H steps at ``stride`` (never across episodes) → drop
chunks holding NaN/inf (counted) → encode → decode → compare with the
normalized, clipped chunk.

The windows → encode → length-histogram pass is :func:`fasttok.lengths.measure_lengths`
(shared with ``build-dp --coverage``); this module adds the decode and the errors.
Percentiles of token length use the inverted CDF: p_q is the smallest length
L such that at least a share q of chunks has ≤ L tokens — the same rule as
``suggested_B``, so p99 == suggested_B["0.99"].
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Iterable

import numpy as np

from fasttok.errors import InputError
from fasttok.lengths import LengthHistogram, measure_lengths
from fasttok.normalize import NormStats
from fasttok.tokenizer import FastTokenizer

COVERAGES = (0.95, 0.99, 1.0)


@dataclass
class TokenStats:
    """Results of :func:`token_stats`; ``to_dict`` is the ``--json`` object."""

    source: str
    horizon: str
    horizon_steps: int
    fps: float | None
    fps_source: str
    action_dim: int
    n_episodes: int
    n_short_episodes: int
    n_chunks: int
    stride: int
    token_length: dict[str, float]
    suggested_B: dict[str, int | None]
    histogram: LengthHistogram
    """chunks per token length (a mapping {L: count}; JSON: {"L": count})."""
    mse: float
    mse_per_dim: list[float]
    max_abs_error: float
    compression_ratio: float
    decode_failures: int
    clipped: dict[str, int]
    nonfinite_chunks_dropped: int
    normalization: str
    tokenizer: dict[str, Any]
    mse_robot_units: list[float] | None = None
    dim_names: list[str] = field(default_factory=list)
    n_values: int = 0
    """action values normalized (steps × dims of the episodes long enough for a chunk)."""
    source_info: dict[str, Any] = field(default_factory=dict)
    """how the source was read: format, topic, field, rate estimates (logs)."""

    @property
    def clipped_share(self) -> float:
        """Share of normalized values that were clipped to [-1, 1]."""
        return self.clipped["normalization"] / self.n_values if self.n_values else 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: NaN (no chunk to measure) becomes null."""
        d = asdict(self)
        d["histogram"] = {str(k): int(v) for k, v in sorted(self.histogram.items())}
        d["clipped"] = {**d["clipped"], "normalization_share": self.clipped_share}
        return _nan_to_none(d)

    def coverage(self, budget: int) -> float:
        """Share of chunks whose encoding has ≤ ``budget`` tokens (0 without chunks)."""
        return 0.0 if self.histogram.n_chunks == 0 else self.histogram.share_within(budget)


def _nan_to_none(obj: Any) -> Any:
    if isinstance(obj, float) and obj != obj:
        return None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan_to_none(v) for v in obj]
    return obj


def length_summary(hist: np.ndarray) -> tuple[dict[str, float], dict[str, int | None]]:
    """From a bincount of token lengths: (summary with mean/std/min/pXX/max, suggested_B)."""
    return LengthHistogram(hist).summary(COVERAGES)


def token_stats(
    tok: FastTokenizer,
    episodes: Iterable[np.ndarray],
    horizon_steps: int,
    *,
    norm: NormStats,
    normalization: str = "quantile stats",
    stride: int = 1,
    batch_chunks: int = 32768,
    source: str = "<episodes>",
    horizon: str | None = None,
    fps: float | None = None,
    fps_source: str = "unknown",
    dim_names: list[str] | None = None,
    robot_units: bool = False,
    on_episode: Callable[[int], None] | None = None,
) -> TokenStats:
    """Encode every full window of every episode and measure lengths and errors.

    ``episodes`` yields (T_i, d) arrays in robot units; ``norm`` maps them to
    [-1, 1]. ``robot_units`` adds the per-dim MSE after denormalization.
    ``on_episode(n_steps)`` is called after each episode (progress bars).
    """
    h = int(horizon_steps)
    sq_sum = sq_sum_robot = None
    max_abs = 0.0
    failures = 0

    def measure_errors(x: np.ndarray, ids: list[list[int]], _lengths: np.ndarray) -> None:
        """Decode one batch and add its reconstruction errors (normalized, and robot units if asked)."""
        nonlocal sq_sum, sq_sum_robot, max_abs, failures
        res = tok.decode(ids, horizon=h, action_dim=x.shape[2])
        failures += res.n_invalid
        ok = res.valid
        err = res.actions[ok] - x[ok]
        sq = (err**2).sum(axis=(0, 1))
        sq_sum = sq if sq_sum is None else sq_sum + sq
        if err.size:
            max_abs = max(max_abs, float(np.abs(err).max()))
        if robot_units:
            er = norm.denormalize(res.actions[ok]) - norm.denormalize(x[ok])
            sqr = (er**2).sum(axis=(0, 1))
            sq_sum_robot = sqr if sq_sum_robot is None else sq_sum_robot + sqr

    measured = measure_lengths(tok, episodes, h, norm.normalize, stride=stride, batch_chunks=batch_chunks,
                               on_batch=measure_errors, on_episode=on_episode)
    d, n_chunks, hist = measured.action_dim, measured.n_chunks, measured.histogram
    if d is None:
        raise InputError(f"{source} holds no episodes")
    good = n_chunks - failures
    mse_dim = (sq_sum / (good * h)) if (sq_sum is not None and good) else np.full(d, np.nan)
    summary, suggested = hist.summary(COVERAGES)
    mean_len = summary["mean"]
    return TokenStats(
        source=source,
        horizon=horizon or f"{h}steps",
        horizon_steps=h,
        fps=fps,
        fps_source=fps_source,
        action_dim=int(d),
        n_episodes=measured.n_episodes,
        n_short_episodes=measured.n_short_episodes,
        n_chunks=n_chunks,
        stride=stride,
        token_length=summary,
        suggested_B=suggested,
        histogram=hist,
        mse=float(np.mean(mse_dim)) if good else float("nan"),
        mse_per_dim=[float(v) for v in mse_dim],
        max_abs_error=max_abs,
        compression_ratio=float(h * d / mean_len) if n_chunks and mean_len > 0 else float("nan"),
        decode_failures=int(failures),
        clipped={"normalization": int(measured.normalization_clipped),
                 "coefficients": int(measured.clamped_coefficients)},
        nonfinite_chunks_dropped=int(measured.nonfinite_chunks_dropped),
        normalization=normalization,
        tokenizer={"sha256": tok.sha256, "path": str(tok.path) if tok.path else None, "vocab_size": tok.vocab_size},
        mse_robot_units=(
            [float(v) for v in sq_sum_robot / (good * h)] if robot_units and sq_sum_robot is not None and good else None
        ),
        dim_names=list(dim_names or []),
        n_values=int(measured.n_values),
    )
