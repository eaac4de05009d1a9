"""``Episodes``: what every reader returns.

Metadata (fps, dimension names, source description) is known up front; the
(T_i, d) float64 action arrays are produced lazily by a factory, so that
iterating never needs the whole file in memory. Iterating twice re-reads the
source (exact quantiles take two passes over DROID-sized logs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from fasttok.errors import InputError


@dataclass
class Episodes:
    """A re-iterable collection of episodes of actions.

    ``fps``: control rate in Hz (None when unknown; seconds-horizons then need
    --fps). ``fps_source``: how it was found (``"meta/info.json"``,
    ``"header stamps (median diff)"``, ``"--fps"``, ...). ``dim_names``: one
    name per action dimension. ``iter_factory()`` returns a fresh iterator of
    (T_i, d) float64 arrays. ``episode_ids`` (optional): the ids of the
    episodes the factory yields, in order, for splitting. ``metadata``:
    reader-specific facts (topic ranking, splits at gaps, tasks ...).
    ``warnings``: lines the CLI prints on stderr.
    """

    source: str
    fps: float | None
    dim_names: list[str]
    iter_factory: Callable[[], Iterator[np.ndarray]]
    fps_source: str = "unknown"
    n_episodes: int | None = None
    n_steps: int | None = None
    format: str = "unknown"
    metadata: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    selected: Sequence[int] | None = None
    """when set, only the episodes at these positions (0-based, in iteration order) are yielded."""

    @property
    def action_dim(self) -> int:
        return len(self.dim_names)

    def __iter__(self) -> Iterator[np.ndarray]:
        if self.selected is None:
            yield from self.iter_factory()
            return
        wanted = set(int(i) for i in self.selected)
        for i, ep in enumerate(self.iter_factory()):
            if i in wanted:
                yield ep

    def with_fps(self, fps: float, source: str = "--fps") -> "Episodes":
        """A copy whose rate is overridden (e.g. by --fps)."""
        if not (math.isfinite(fps) and fps > 0):
            raise InputError(f"--fps must be a positive finite rate in Hz, got {fps}", hint="e.g. --fps 50")
        return replace(self, fps=float(fps), fps_source=source)

    def subset(self, positions: Sequence[int], label: str) -> "Episodes":
        """A view yielding only the episodes at ``positions`` (0-based)."""
        positions = [int(p) for p in positions]
        if self.selected is not None:
            positions = [int(self.selected[p]) for p in positions]
        return replace(
            self,
            selected=sorted(int(p) for p in positions),
            n_episodes=len(positions),
            n_steps=None,
            metadata={**self.metadata, "subset": label},
        )

    def count(self) -> int:
        """Number of episodes (iterates once when unknown)."""
        if self.n_episodes is None:
            self.n_episodes = sum(1 for _ in self)
        return self.n_episodes

    def split(self, val_fraction: float, seed: int = 0) -> tuple["Episodes", "Episodes"]:
        """Split by episode into (train, val); val gets round(fraction·n) episodes, at least 1 when fraction > 0."""
        n = self.count()
        if not 0.0 <= val_fraction < 1.0:
            raise InputError(f"--val-episodes must be in [0, 1), got {val_fraction}")
        n_val = int(round(val_fraction * n))
        if val_fraction > 0 and n_val == 0 and n >= 2:
            n_val = 1
        if n_val >= n:
            raise InputError(f"only {n} episode(s): too few to hold out {val_fraction:.0%} for validation")
        order = np.random.default_rng(seed).permutation(n)
        val = sorted(order[:n_val].tolist())
        train = sorted(order[n_val:].tolist())
        return self.subset(train, "train"), self.subset(val, "val")

    def summary(self) -> dict[str, Any]:
        """JSON-ready description (no data read)."""
        return {
            "source": self.source,
            "format": self.format,
            "fps": self.fps,
            "fps_source": self.fps_source,
            "action_dim": self.action_dim,
            "dim_names": self.dim_names,
            "n_episodes": self.n_episodes,
            "n_steps": self.n_steps,
        }


def from_arrays(
    arrays: Sequence[np.ndarray],
    *,
    source: str = "<arrays>",
    fps: float | None = None,
    fps_source: str = "given",
    dim_names: list[str] | None = None,
    format: str = "arrays",
) -> Episodes:
    """Episodes from in-memory (T_i, d) arrays (all of one d)."""
    eps = [np.asarray(a, dtype=np.float64) for a in arrays]
    for a in eps:
        if a.ndim != 2:
            raise InputError(f"each episode must be a (T, d) array, got shape {a.shape}")
    dims = {a.shape[1] for a in eps}
    if len(dims) > 1:
        raise InputError(f"episodes have varying action dimension {sorted(dims)}")
    d = dims.pop() if dims else 0
    names = dim_names or [f"a{i}" for i in range(d)]
    return Episodes(
        source=source,
        fps=fps,
        dim_names=names,
        iter_factory=lambda: iter(eps),
        fps_source=fps_source if fps is not None else "unknown",
        n_episodes=len(eps),
        n_steps=int(sum(len(a) for a in eps)),
        format=format,
    )
