"""The one NaN/inf check of all readers: count and keep, or refuse with ``--strict``.

Array readers (npz, npy, parquet, LeRobot) count per episode with
:class:`NonFinite`; log readers count per message block by block and use the
same texts (:func:`nonfinite_warning`, :func:`nonfinite_error`). Kept values
are reported in :attr:`fasttok.episodes.Episodes.counts` (``nonfinite_values``).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Hashable

import numpy as np

from fasttok.episodes import Episodes
from fasttok.errors import SourceError

STRICT_HINT = "clean the data, or drop --strict to keep them (stats/train then drop the chunks that contain them)"


def nonfinite_warning(total: int, n_units: int, unit: str, prefix: str = "", detail: str = "") -> str:
    """The warning for ``total`` NaN/inf values kept in ``n_units`` episodes or messages (``unit``)."""
    return (f"{prefix}{total} NaN/inf value(s) in {n_units} {unit}(s){detail}; kept as-is, "
            "stats/train drop the chunks that contain them (--strict refuses them)")


def nonfinite_error(what: str, hint: str = STRICT_HINT) -> SourceError:
    """The ``--strict`` refusal: ``what`` says where and how many (``"episode 3 of x.npz has 2 NaN/inf value(s)"``)."""
    return SourceError(what, hint=hint)


def count_nonfinite(a: np.ndarray) -> int:
    """Number of NaN/inf entries of an array."""
    fin = np.isfinite(a)
    return 0 if fin.all() else int(a.size - np.count_nonzero(fin))


class NonFinite:
    """Per-episode NaN/inf counts of one source, ``where`` naming it in messages."""

    def __init__(self, where: str, strict: bool) -> None:
        self.where, self.strict = where, strict
        self.per_episode: dict[Hashable, int] = {}

    def add(self, label: Hashable, n_bad: int) -> None:
        """Count ``n_bad`` values of episode ``label`` (refused with ``strict``)."""
        if not n_bad:
            return
        if self.strict:
            raise nonfinite_error(f"episode {label} of {self.where} has {n_bad} NaN/inf value(s)")
        self.per_episode[label] = self.per_episode.get(label, 0) + int(n_bad)

    def check(self, a: np.ndarray, label: Hashable) -> None:
        """Count the NaN/inf values of episode ``label``'s (T, d) array."""
        self.add(label, count_nonfinite(a))

    def finish(self, episodes: Episodes, **changes: Any) -> Episodes:
        """``episodes`` with the count in ``counts.nonfinite_values`` and, when any, the warning."""
        total = int(sum(self.per_episode.values()))
        warnings = list(episodes.warnings)
        if total:
            worst = sorted(self.per_episode.items(), key=lambda kv: -kv[1])[:3]
            listed = ", ".join(f"episode {k}: {v}" for k, v in worst)
            warnings.append(nonfinite_warning(total, len(self.per_episode), "episode", detail=f" ({listed})"))
        return replace(episodes, warnings=warnings, counts=replace(episodes.counts, nonfinite_values=total), **changes)
