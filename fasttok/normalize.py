"""Action normalization to [-1, 1] and back, with exact statistics.

Quantile (default, as openpi/LeRobot do for FAST)::

    y = clip(2·(x − q01)/(q99 − q01 + 1e-6) − 1, −1, 1)

Z-score::

    y = clip((x − mean)/(std + 1e-6), −1, 1)   (an explicit choice; FAST needs [-1, 1])

q01/q99 are computed *exactly* over all actions of the source (numpy's
default linear interpolation between order statistics), in bounded memory: a
source with at most ``in_memory_limit`` values is quantiled in memory; larger
ones take three streaming passes (moments, a fine histogram that locates the
needed order statistics, then the values inside the located bins).

A constant dimension (q99 == q01 or std == 0) maps to 0 and back to its value.

``norm_stats.json`` schema (format 1)::

    {"format": 1, "kind": "fasttok-norm-stats", "mode": "quantile"|"zscore",
     "names": [str, ...], "count": int,
     "q01": [...], "q99": [...], "mean": [...], "std": [...], "min": [...], "max": [...],
     "source": str | null}
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Literal

import numpy as np

from fasttok.artifacts import write_json_atomic
from fasttok.errors import ArtifactError, InputError

EPS = 1e-6
NORM_FORMAT = 1
Mode = Literal["quantile", "zscore"]


@dataclass
class NormStats:
    """Per-dimension statistics (each a (d,) float64 array) and the mode that uses them."""

    mode: Mode
    q01: np.ndarray
    q99: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    min: np.ndarray
    max: np.ndarray
    count: int
    names: list[str] = field(default_factory=list)
    source: str | None = None

    @property
    def dim(self) -> int:
        return int(self.q01.shape[0])

    def _affine(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(center, half_range, constant_mask) so that y = (x − center)/half_range."""
        if self.mode == "quantile":
            span = self.q99 - self.q01
            center = self.q01 + (span + EPS) / 2.0
            half = (span + EPS) / 2.0
            const = span <= 0
        elif self.mode == "zscore":
            center, half = self.mean, self.std + EPS
            const = self.std <= 0
        else:  # pragma: no cover - guarded at construction
            raise InputError(f"unknown normalization mode '{self.mode}'")
        return center, half, const

    def normalize(self, x: np.ndarray) -> tuple[np.ndarray, int]:
        """Robot units (..., d) → normalized (..., d) in [-1, 1], and the count of clipped values."""
        x = np.asarray(x, dtype=np.float64)
        self._check_dim(x)
        center, half, const = self._affine()
        if self.mode == "quantile":
            y = 2.0 * (x - self.q01) / (self.q99 - self.q01 + EPS) - 1.0
        else:
            y = (x - center) / half
        if const.any():
            y = np.where(const, 0.0, y)
        clipped = int(np.count_nonzero((y < -1.0) | (y > 1.0)))
        return np.clip(y, -1.0, 1.0), clipped

    def denormalize(self, y: np.ndarray) -> np.ndarray:
        """Normalized (..., d) → robot units (..., d) (the inverse, up to clipping)."""
        y = np.asarray(y, dtype=np.float64)
        self._check_dim(y)
        if self.mode == "quantile":
            x = (y + 1.0) / 2.0 * (self.q99 - self.q01 + EPS) + self.q01
        else:
            center, half, _ = self._affine()
            x = y * half + center
        _, _, const = self._affine()
        if const.any():
            base = self.q01 if self.mode == "quantile" else self.mean
            x = np.where(const, base, x)
        return x

    def _check_dim(self, x: np.ndarray) -> None:
        if x.shape[-1] != self.dim:
            raise InputError(
                f"actions have {x.shape[-1]} dims but the normalization stats have {self.dim}",
                hint="use stats computed on this kind of data",
            )

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": NORM_FORMAT,
            "kind": "fasttok-norm-stats",
            "mode": self.mode,
            "names": list(self.names),
            "count": int(self.count),
            **{k: getattr(self, k).tolist() for k in ("q01", "q99", "mean", "std", "min", "max")},
            "source": self.source,
        }

    def save(self, path: str | Path) -> None:
        write_json_atomic(path, self.to_dict())

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "norm stats") -> "NormStats":
        if d.get("format") != NORM_FORMAT:
            raise ArtifactError(f"{where} has format {d.get('format')!r}, expected {NORM_FORMAT}")
        try:
            arrays = {k: np.asarray(d[k], dtype=np.float64) for k in ("q01", "q99", "mean", "std", "min", "max")}
        except KeyError as exc:
            raise ArtifactError(f"{where} lacks '{exc.args[0]}'") from None
        mode = d.get("mode", "quantile")
        if mode not in ("quantile", "zscore"):
            raise ArtifactError(f"{where}: unknown mode '{mode}'")
        return cls(mode=mode, count=int(d.get("count", 0)), names=list(d.get("names", [])), source=d.get("source"), **arrays)

    @classmethod
    def load(cls, path: str | Path) -> "NormStats":
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ArtifactError(f"cannot read {path}: {exc}") from None
        return cls.from_dict(d, where=str(path))

    def with_mode(self, mode: Mode) -> "NormStats":
        return NormStats(mode, self.q01, self.q99, self.mean, self.std, self.min, self.max, self.count, self.names, self.source)

    @classmethod
    def from_lerobot_stats(cls, stats: dict[str, Any], names: list[str] | None = None) -> "NormStats":
        """From one feature of a LeRobot ``meta/stats.json`` (per-episode-aggregated q01/q99)."""
        need = ("q01", "q99", "mean", "std", "min", "max")
        missing = [k for k in need if k not in stats]
        if missing:
            raise InputError(f"the dataset's stats.json lacks {missing} for this feature (v2.1 has no quantiles)")
        arrays = {k: np.asarray(stats[k], dtype=np.float64).reshape(-1) for k in need}
        count = int(np.asarray(stats.get("count", [0])).reshape(-1)[0])
        return cls(mode="quantile", count=count, names=names or [], source="meta/stats.json", **arrays)


def compute_norm_stats(
    episodes: Iterable[np.ndarray] | Callable[[], Iterator[np.ndarray]],
    mode: Mode = "quantile",
    *,
    names: list[str] | None = None,
    source: str | None = None,
    in_memory_limit: int = 8_000_000,
) -> NormStats:
    """Exact statistics over all actions of ``episodes``.

    ``episodes``: a re-iterable of (T_i, d) arrays (an :class:`Episodes`, a
    list) or a zero-argument factory returning a fresh iterator. Sources
    larger than ``in_memory_limit`` values are streamed three times.
    """
    if mode not in ("quantile", "zscore"):
        raise InputError(f"unknown normalization '{mode}'", hint="use quantile or zscore")
    factory = episodes if callable(episodes) and not hasattr(episodes, "__iter__") else (lambda: iter(episodes))

    # pass 1: count, moments, min/max; keep values while small
    count = 0
    mean = m2 = lo = hi = None
    kept: list[np.ndarray] | None = []
    kept_size = 0
    with np.errstate(over="ignore", invalid="ignore"):  # huge values are reported below, not warned
        for ep in factory():
            a = np.asarray(ep, dtype=np.float64)
            if a.ndim != 2 or a.shape[0] == 0:
                continue
            if not np.isfinite(a).all():
                a = a[np.isfinite(a).all(axis=1)]
                if a.shape[0] == 0:
                    continue
            n_b = a.shape[0]
            mean_b = a.mean(axis=0)
            m2_b = ((a - mean_b) ** 2).sum(axis=0)
            if mean is None:
                mean, m2, lo, hi, count = mean_b, m2_b, a.min(axis=0), a.max(axis=0), n_b
            else:
                if a.shape[1] != mean.shape[0]:
                    raise InputError(f"episodes have varying action dimension ({mean.shape[0]} and {a.shape[1]})")
                total = count + n_b
                delta = mean_b - mean
                mean = mean + delta * n_b / total
                m2 = m2 + m2_b + delta**2 * count * n_b / total
                lo, hi = np.minimum(lo, a.min(axis=0)), np.maximum(hi, a.max(axis=0))
                count = total
            if kept is not None:
                kept.append(a)
                kept_size += a.size
                if kept_size > in_memory_limit:
                    kept = None
    if mean is None or count == 0:
        raise InputError("no finite actions to compute normalization statistics from")
    with np.errstate(over="ignore", invalid="ignore"):
        std = np.sqrt(m2 / count)
    if not (np.isfinite(std).all() and np.isfinite(mean).all()):
        raise InputError(
            "actions are too large for float64 statistics (the variance overflows)",
            hint="check the units of the source, or select other --dims",
        )
    if kept is not None:
        allv = np.concatenate(kept)
        q01, q99 = np.quantile(allv, [0.01, 0.99], axis=0)
    else:
        q01, q99 = _streamed_quantiles(factory, count, lo, hi, (0.01, 0.99))
    return NormStats(
        mode=mode, q01=np.asarray(q01), q99=np.asarray(q99), mean=mean, std=std, min=lo, max=hi,
        count=int(count), names=names or [], source=source,
    )


def _streamed_quantiles(factory, count: int, lo: np.ndarray, hi: np.ndarray, qs: tuple[float, ...], bins: int = 1 << 16):
    """Exact linear-interpolated quantiles by locating order statistics with a histogram."""
    d = lo.shape[0]
    # the order statistics needed for each quantile: floor(h) and floor(h)+1
    ranks = []
    for q in qs:
        h = (count - 1) * q
        k = int(np.floor(h))
        ranks.append((k, min(k + 1, count - 1), h - k))
    width = np.where(hi > lo, (hi - lo) / bins, 1.0)
    hist = np.zeros((d, bins), dtype=np.int64)
    for ep in factory():
        a = _finite(ep)
        if a is None:
            continue
        idx = np.clip(((a - lo) / width).astype(np.int64), 0, bins - 1)
        for j in range(d):
            hist[j] += np.bincount(idx[:, j], minlength=bins)
    cum = np.cumsum(hist, axis=1)
    needed = sorted({r for k0, k1, _ in ranks for r in (k0, k1)})
    # per dim: which bin holds each needed rank, and how many values precede that bin
    target_bins = {j: {} for j in range(d)}
    for j in range(d):
        for r in needed:
            b = int(np.searchsorted(cum[j], r, side="right"))
            before = int(cum[j][b - 1]) if b > 0 else 0
            target_bins[j][r] = (b, before)
    gathered: dict[tuple[int, int], list[np.ndarray]] = {}
    for ep in factory():
        a = _finite(ep)
        if a is None:
            continue
        idx = np.clip(((a - lo) / width).astype(np.int64), 0, bins - 1)
        for j in range(d):
            for b, _ in set(target_bins[j].values()):
                sel = a[idx[:, j] == b, j]
                if sel.size:
                    gathered.setdefault((j, b), []).append(sel)
    out = []
    for k0, k1, frac in ranks:
        vals = np.empty(d)
        for j in range(d):
            def order_stat(r: int) -> float:
                b, before = target_bins[j][r]
                v = np.sort(np.concatenate(gathered[(j, b)]))
                return float(v[r - before])
            x0, x1 = order_stat(k0), order_stat(k1)
            vals[j] = x0 + frac * (x1 - x0)
        out.append(vals)
    return tuple(out)


def _finite(ep) -> np.ndarray | None:
    a = np.asarray(ep, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] == 0:
        return None
    if not np.isfinite(a).all():
        a = a[np.isfinite(a).all(axis=1)]
    return a if a.shape[0] else None
