"""Token-length and reconstruction statistics of a tokenizer on real episodes.

The pipeline, streamed in batches of chunks (bounded memory):

episodes (T_i, d) in robot units → normalize (clip to [-1, 1], counted) →
every full window of H steps at ``stride`` (never across episodes) → drop
chunks holding NaN/inf (counted) → encode → decode → compare with the
normalized, clipped chunk.

Percentiles of token length use the inverted CDF: p_q is the smallest length
L such that at least a share q of chunks has ≤ L tokens — the same rule as
``suggested_B``, so p99 == suggested_B["0.99"].
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Iterable

import numpy as np

from fasttok.chunks import normalized_windows
from fasttok.errors import InputError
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
    histogram: dict[int, int]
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
        """Share of chunks whose encoding has ≤ ``budget`` tokens."""
        total = sum(self.histogram.values())
        if total == 0:
            return 0.0
        return sum(v for k, v in self.histogram.items() if k <= budget) / total


def _nan_to_none(obj: Any) -> Any:
    if isinstance(obj, float) and obj != obj:
        return None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan_to_none(v) for v in obj]
    return obj


def length_summary(hist: np.ndarray) -> tuple[dict[str, float], dict[str, int]]:
    """From a bincount of token lengths: (summary with mean/std/min/pXX/max, suggested_B)."""
    total = int(hist.sum())
    if total == 0:
        empty = {k: float("nan") for k in ("mean", "std", "min", "p50", "p90", "p95", "p99", "max")}
        return empty, {f"{c}": None for c in COVERAGES}
    lengths = np.arange(hist.size)
    mean = float((hist * lengths).sum() / total)
    std = float(np.sqrt((hist * (lengths - mean) ** 2).sum() / total))
    cum = np.cumsum(hist)

    def pct(q: float) -> int:
        need = max(1, math.ceil(q * total - 1e-9))
        return int(np.searchsorted(cum, need, side="left"))

    nz = np.flatnonzero(hist)
    summary = {
        "mean": mean,
        "std": std,
        "min": int(nz[0]),
        "p50": pct(0.50),
        "p90": pct(0.90),
        "p95": pct(0.95),
        "p99": pct(0.99),
        "max": int(nz[-1]),
    }
    suggested = {str(c): (int(nz[-1]) if c >= 1.0 else pct(c)) for c in COVERAGES}
    return summary, suggested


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
    if stride < 1:
        raise InputError(f"--stride must be ≥ 1, got {stride}")
    h = int(horizon_steps)
    hist = np.zeros(1, dtype=np.int64)
    d: int | None = None
    sq_sum = sq_sum_robot = None
    max_abs = 0.0
    n_chunks = n_eps = n_short = failures = nonfinite = clipped_norm = n_values = 0
    coef_clamped = 0

    pending: list[np.ndarray] = []
    pending_n = 0

    def flush() -> None:
        nonlocal hist, sq_sum, sq_sum_robot, max_abs, n_chunks, failures, coef_clamped, pending, pending_n
        if not pending_n:
            return
        x = np.ascontiguousarray(np.concatenate(pending))
        pending, pending_n = [], 0
        ids, report = tok.encode_with_report(x)
        coef_clamped += report.clamped
        lengths = np.fromiter((len(s) for s in ids), dtype=np.int64, count=len(ids))
        top = int(lengths.max()) + 1
        if top > hist.size:
            hist = np.concatenate([hist, np.zeros(top - hist.size, dtype=np.int64)])
        hist += np.bincount(lengths, minlength=hist.size)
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
        n_chunks += len(ids)

    for ep in episodes:
        a = np.asarray(ep, dtype=np.float64)
        if a.ndim != 2:
            raise InputError(f"an episode has shape {a.shape}, expected (T, d)")
        if d is None:
            d = a.shape[1]
        elif a.shape[1] != d:
            raise InputError(f"episodes have varying action dimension ({d} and {a.shape[1]})")
        n_eps += 1
        if on_episode:
            on_episode(len(a))
        if len(a) < h:
            n_short += 1
            continue
        w, c, dropped = normalized_windows(a, h, stride, norm.normalize)
        clipped_norm += c
        n_values += a.size
        nonfinite += dropped
        if len(w):
            pending.append(w)
            pending_n += len(w)
        if pending_n >= batch_chunks:
            flush()
    flush()
    if d is None:
        raise InputError(f"{source} holds no episodes")
    good = n_chunks - failures
    mse_dim = (sq_sum / (good * h)) if (sq_sum is not None and good) else np.full(d, np.nan)
    summary, suggested = length_summary(hist)
    mean_len = summary["mean"]
    return TokenStats(
        source=source,
        horizon=horizon or f"{h}steps",
        horizon_steps=h,
        fps=fps,
        fps_source=fps_source,
        action_dim=int(d),
        n_episodes=n_eps,
        n_short_episodes=n_short,
        n_chunks=n_chunks,
        stride=stride,
        token_length=summary,
        suggested_B=suggested,
        histogram={int(k): int(v) for k, v in enumerate(hist) if v},
        mse=float(np.mean(mse_dim)) if good else float("nan"),
        mse_per_dim=[float(v) for v in mse_dim],
        max_abs_error=max_abs,
        compression_ratio=float(h * d / mean_len) if n_chunks and mean_len > 0 else float("nan"),
        decode_failures=int(failures),
        clipped={"normalization": int(clipped_norm), "coefficients": int(coef_clamped)},
        nonfinite_chunks_dropped=int(nonfinite),
        normalization=normalization,
        tokenizer={"sha256": tok.sha256, "path": str(tok.path) if tok.path else None, "vocab_size": tok.vocab_size},
        mse_robot_units=(
            [float(v) for v in sq_sum_robot / (good * h)] if robot_units and sq_sum_robot is not None and good else None
        ),
        dim_names=list(dim_names or []),
        n_values=int(n_values),
    )
