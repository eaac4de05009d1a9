"""Normalization statistics: the rule, its inverse, validation, and fasttok's own file.

Quantile (default; openpi's rule for FAST, then fasttok's clip)::

    y = clip((x − q01)/(q99 − q01 + 1e-6)·2 − 1, −1, 1)
    x = (y + 1)/2·(q99 − q01 + 1e-6) + q01                 (inverse)

Z-score (an explicit choice; openpi's rule, then the clip)::

    y = clip((x − mean)/(std + 1e-6), −1, 1)
    x = y·(std + 1e-6) + mean                               (inverse)

q01/q99 come from :func:`fasttok.normalize.compute_norm_stats` (exact) or from a file.

Constant dimensions get no special case, as in openpi: with q01 == q99 the
rule gives exactly −1 at x = q01 (and ±1 after the clip for any other value);
the inverse maps −1 back to q01. Z-score likewise gives 0 at x = mean when
std == 0. The clip to [−1, 1] is fasttok's own addition (openpi does not
clip; FAST needs [−1, 1]).

Validation (:meth:`NormStats.validate`, run on every load): every stat is a
list of d ≥ 1 finite numbers, the same d for all; q99 ≥ q01, std ≥ 0 and
max ≥ min on every dimension. A dimension with q01 == q99 (no spread between
the 1st and 99th percentile: padded, or held at one value 98 % of the time)
is *constant* and allowed; q99 < q01 is always an error. A file's dimension
count is checked against the data's before any work (one line naming the
file).

Files in other formats (openpi's, LeRobot's) are read by :mod:`fasttok.normfiles`;
which stats a command uses is chosen by :mod:`fasttok.normchoice` (``--norm-stats``).

fasttok's ``norm_stats.json`` schema (format 1)::

    {"format": 1, "kind": "fasttok-norm-stats", "mode": "quantile"|"zscore",
     "names": [str, ...], "count": int,
     "q01": [...], "q99": [...], "mean": [...], "std": [...], "min": [...] | null, "max": [...] | null,
     "source": str | null,
     "norm_stats": {"actions": {"mean", "std", "q01", "q99"}}}   (optional: openpi's block)

The optional ``norm_stats`` block (written when ``export_openpi`` is set,
``fasttok train --export-norm-stats openpi``) makes the same file readable by
openpi's ``normalize.load(dir)``, which ignores the other keys.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from fasttok.artifacts import load_json_object, write_json_atomic
from fasttok.errors import ArtifactError, InputError
from fasttok.typing import DimStat, Normalized, RobotUnits

EPS = 1e-6
NORM_FORMAT = 1
Mode = Literal["quantile", "zscore"]
STAT_KEYS = ("q01", "q99", "mean", "std", "min", "max")
OPENPI_KEYS = ("mean", "std", "q01", "q99")


@dataclass
class NormStats:
    """Per-dimension statistics (each a (d,) float64 array) and the mode that uses them.

    ``min``/``max`` are None when the file they came from has none (openpi's
    ``norm_stats.json``). ``origin``: the file they were read from (named in
    error messages; not saved). ``export_openpi``: also write openpi's
    ``norm_stats`` block when saved.
    """

    mode: Mode
    q01: DimStat
    q99: DimStat
    mean: DimStat
    std: DimStat
    min: DimStat | None
    max: DimStat | None
    count: int
    names: list[str] = field(default_factory=list)
    source: str | None = None
    origin: str | None = None
    export_openpi: bool = False

    @property
    def dim(self) -> int:
        return int(self.q01.shape[0])

    def slope(self) -> np.ndarray:
        """(d,) normalized units per robot unit: the derivative of :meth:`normalize` inside its clip range."""
        if self.mode == "quantile":
            return 2.0 / (np.asarray(self.q99, dtype=np.float64) - self.q01 + EPS)
        return 1.0 / (np.asarray(self.std, dtype=np.float64) + EPS)

    def normalize(self, x: RobotUnits) -> tuple[Normalized, int]:
        """Robot units (..., d) → normalized (..., d) in [-1, 1], and the count of clipped values.

        openpi's rule, then fasttok's clip: quantile ``(x − q01)/(q99 − q01 + 1e-6)·2 − 1``,
        z-score ``(x − mean)/(std + 1e-6)``; no special case for constant dims.
        """
        x = np.asarray(x, dtype=np.float64)
        self._check_dim(x)
        with np.errstate(over="ignore"):
            if self.mode == "quantile":
                y = (x - self.q01) / (self.q99 - self.q01 + EPS) * 2.0 - 1.0
            else:
                y = (x - self.mean) / (self.std + EPS)
        clipped = int(np.count_nonzero((y < -1.0) | (y > 1.0)))
        return np.clip(y, -1.0, 1.0), clipped

    def denormalize(self, y: Normalized) -> RobotUnits:
        """Normalized (..., d) → robot units (..., d): openpi's inverse, exact up to the clip.

        quantile ``(y + 1)/2·(q99 − q01 + 1e-6) + q01`` (−1 → q01 on a constant dim),
        z-score ``y·(std + 1e-6) + mean``.
        """
        y = np.asarray(y, dtype=np.float64)
        self._check_dim(y)
        if self.mode == "quantile":
            return (y + 1.0) / 2.0 * (self.q99 - self.q01 + EPS) + self.q01
        return y * (self.std + EPS) + self.mean

    def _check_dim(self, x: np.ndarray) -> None:
        if x.shape[-1] != self.dim:
            raise InputError(
                f"{self.origin or 'the normalization stats'}: the stats have {self.dim} dimension(s) "
                f"but the actions have {x.shape[-1]}",
                hint="use norm stats computed on this data, or select its dims with --dims",
            )

    def check_dim(self, d: int, data: str = "the data") -> None:
        """Refuse stats whose dimension count differs from the data's ``d`` (one line naming the file)."""
        if int(d) != self.dim:
            raise InputError(
                f"{self.origin or 'the normalization stats'} has {self.dim} dimension(s) but {data} has {d}",
                hint="use norm stats computed on this data, e.g. --norm-stats source, or select dims with --dims",
            )

    def _dim_name(self, j: int) -> str:
        return f"dimension {j}" + (f" ({self.names[j]})" if j < len(self.names) else "")

    def validate(self, where: str | None = None) -> "NormStats":
        """Refuse impossible stats (see the module docstring); returns self.

        Raises :class:`ArtifactError` naming ``where`` (default: ``origin``)
        and the first bad dimension.
        """
        where = where or self.origin or "norm stats"
        if self.mode not in ("quantile", "zscore"):
            raise ArtifactError(f"{where}: unknown mode '{self.mode}'", hint="quantile or zscore")
        present = {k: getattr(self, k) for k in STAT_KEYS if getattr(self, k) is not None}
        if self.q01.ndim != 1 or self.q01.shape[0] == 0:
            raise ArtifactError(f"{where}: q01 must be a non-empty list of numbers (one per dimension)")
        for k, v in present.items():
            if v.ndim != 1 or v.shape[0] != self.dim:
                raise ArtifactError(
                    f"{where}: '{k}' has shape {list(v.shape)}, but q01 has {self.dim} value(s)",
                    hint="every stat must be a list of one number per dimension, the same length for all",
                )
        for k, v in present.items():
            bad = np.flatnonzero(~np.isfinite(v))
            if bad.size:
                j = int(bad[0])
                raise ArtifactError(f"{where}: {k} is {v[j]} on {self._dim_name(j)} ({bad.size} non-finite value(s) in {k})",
                                    hint="recompute the stats, e.g. with --norm-stats source")
        for lo, hi in (("q01", "q99"), ("min", "max")):
            if lo in present and hi in present:
                bad = np.flatnonzero(present[hi] < present[lo])
                if bad.size:
                    j = int(bad[0])
                    raise ArtifactError(
                        f"{where}: {hi} < {lo} on {self._dim_name(j)} ({float(present[hi][j])!r} < {float(present[lo][j])!r})",
                        hint="the file's stats are swapped or corrupt; recompute them, e.g. with --norm-stats source",
                    )
        bad = np.flatnonzero(self.std < 0)
        if bad.size:
            j = int(bad[0])
            raise ArtifactError(f"{where}: std is negative on {self._dim_name(j)} ({float(self.std[j])!r})",
                                hint="recompute the stats, e.g. with --norm-stats source")
        return self

    def to_dict(self) -> dict[str, Any]:
        out = {
            "format": NORM_FORMAT,
            "kind": "fasttok-norm-stats",
            "mode": self.mode,
            "names": list(self.names),
            "count": int(self.count),
            **{k: (None if getattr(self, k) is None else getattr(self, k).tolist()) for k in STAT_KEYS},
            "source": self.source,
        }
        if self.export_openpi:
            out["norm_stats"] = {"actions": self.openpi_entry()}
        return out

    def openpi_entry(self) -> dict[str, list[float]]:
        """openpi's per-key entry: {"mean", "std", "q01", "q99"} as lists."""
        return {k: getattr(self, k).tolist() for k in OPENPI_KEYS}

    def save(self, path: str | Path) -> None:
        write_json_atomic(path, self.to_dict())

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "norm stats") -> "NormStats":
        if d.get("format") != NORM_FORMAT:
            raise ArtifactError(f"{where} has format {d.get('format')!r}, expected {NORM_FORMAT}")
        missing = [k for k in ("q01", "q99", "mean", "std") if k not in d]
        if missing:
            raise ArtifactError(f"{where} lacks '{missing[0]}'")
        arrays: dict[str, Any] = {k: _stat_array(d.get(k), k, where) for k in STAT_KEYS}
        mode = d.get("mode", "quantile")
        if mode not in ("quantile", "zscore"):
            raise ArtifactError(f"{where}: unknown mode '{mode}'")
        count = d.get("count", 0)
        if not isinstance(count, int) or isinstance(count, bool):
            raise ArtifactError(f"{where}: count is {count!r}, expected an integer")
        names = d.get("names") or []
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise ArtifactError(f"{where}: names must be a list of strings")
        source = d.get("source")
        return cls(mode=mode, count=count, names=names, source=source if isinstance(source, str) else None,
                   origin=where, export_openpi="norm_stats" in d, **arrays).validate()

    @classmethod
    def load(cls, path: str | Path) -> "NormStats":
        return cls.from_dict(load_json_object(path, ArtifactError), where=str(path))

    def with_mode(self, mode: Mode) -> "NormStats":
        return NormStats(mode, self.q01, self.q99, self.mean, self.std, self.min, self.max, self.count, self.names,
                         self.source, self.origin, self.export_openpi)

    @classmethod
    def from_lerobot_stats(cls, stats: dict[str, Any], names: list[str] | None = None,
                           where: str = "meta/stats.json") -> "NormStats":
        """From one feature of a LeRobot ``meta/stats.json`` (per-episode-aggregated q01/q99)."""
        missing = [k for k in STAT_KEYS if k not in stats]
        if missing:
            raise InputError(f"{where} lacks {missing} for this feature (v2.1 has no quantiles)")
        arrays: dict[str, Any] = {k: _stat_array(stats[k], k, where, flatten=True) for k in STAT_KEYS}
        count = int(np.asarray(stats.get("count", [0])).reshape(-1)[0])
        return cls(mode="quantile", count=count, names=names or [], source="meta/stats.json", origin=where,
                   **arrays).validate()


def _stat_array(v: Any, key: str, where: str, flatten: bool = False) -> np.ndarray | None:
    """A stat's values as a float64 array (None stays None); a non-number is an :class:`ArtifactError`."""
    if v is None:
        return None
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ArtifactError(f"{where}: '{key}' is not a list of numbers", hint="recompute the stats") from None
    return a.reshape(-1) if flatten else a


_MOVED = {"FILE_FORMATS": "fasttok.normfiles", "detect_format": "fasttok.normfiles",
          "read_norm_stats_file": "fasttok.normfiles", "NORM_KEYWORDS": "fasttok.normchoice",
          "norm_stats_from_spec": "fasttok.normchoice", "check_norm_spec": "fasttok.normchoice",
          "NormChoice": "fasttok.normchoice", "resolve_norm_stats": "fasttok.normchoice"}
"""Names that lived here before the files and the resolver got modules of their own."""


def __getattr__(name: str) -> Any:
    """``fasttok.normstats.<name>`` for a name in :data:`_MOVED` (code written against the old module;
    imported on use, since those modules import this one)."""
    if name in _MOVED:
        import importlib

        return getattr(importlib.import_module(_MOVED[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
