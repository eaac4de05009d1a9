"""``fasttok eval --grid``: the cross product of settings, each point the same tasks × seeds, in one run.

A spec is ``key=v1,v2,...``; several specs multiply (``--grid protocol=sync,realfast
--grid delay=0,4,8``: 6 points, the first key varying slowest). Keys:

* ``protocol``: sync, realfast, naive-async, restricted;
* ``delay``: a fixed delay d in control steps, or ``measured`` (wall time: see
  :mod:`fasttok.sim.runs`);
* ``horizon`` / ``execute``: m (expert) / s, in steps (``4``, ``4steps``) or
  time (``50ms``, at the simulator's 80 Hz);
* ``samples`` (N ≥ 1) and ``temperature`` (τ ≥ 0): a policy run's decoding.

Every point is checked (:func:`fasttok.sim.evaluate.check_config`) before any
episode runs; a point that cannot run is named in the one-line error.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from fasttok.errors import FasttokError, HorizonError, InputError
from fasttok.sim.env import SIM_FPS
from fasttok.sim.evaluate import REPORT_FORMAT, EvalConfig, EvalReport, check_config
from fasttok.sim.protocols import PROTOCOLS

GRID_KIND = "fasttok-eval-grid"
GRID_KEYS = ("protocol", "delay", "horizon", "execute", "samples", "temperature")
"""The settings ``--grid key=v1,v2`` may vary (horizon/execute given as times use Meta-World's SIM_FPS)."""


def _int(key: str, text: str, low: int) -> int:
    try:
        v = int(text)
    except ValueError:
        raise InputError(f"--grid {key}: '{text}' is not an integer") from None
    if v < low:
        raise InputError(f"--grid {key}: {v} must be ≥ {low}")
    return v


def _value(key: str, text: str) -> Any:
    """One grid value, parsed and range-checked."""
    if key == "protocol":
        if text not in PROTOCOLS:
            raise InputError(f"--grid protocol: unknown protocol '{text}'", hint=f"use {', '.join(PROTOCOLS)}")
        return text
    if key == "delay":
        return "measured" if text.lower() == "measured" else _int(key, text, 0)
    if key == "samples":
        return _int(key, text, 1)
    if key == "temperature":
        try:
            t = float(text)
        except ValueError:
            raise InputError(f"--grid temperature: '{text}' is not a number") from None
        if not (t >= 0 and math.isfinite(t)):
            raise InputError(f"--grid temperature: {text} must be ≥ 0")
        return t
    from fasttok.horizon import parse_horizon

    try:
        steps = parse_horizon(text).to_steps(SIM_FPS)
    except HorizonError as exc:
        raise InputError(f"--grid {key}: {exc.message}", hint=exc.hint) from None
    if steps < 1:
        raise InputError(f"--grid {key}: {text} must be ≥ 1 step")
    return steps


@dataclass(frozen=True)
class Grid:
    """Parsed specs: ``keys`` in the order given and each key's values (parsed; ``delay`` may be "measured")."""

    keys: tuple[str, ...]
    values: tuple[tuple[Any, ...], ...]

    def points(self) -> list[dict[str, Any]]:
        """Every combination, the first key varying slowest."""
        return [dict(zip(self.keys, combo)) for combo in itertools.product(*self.values)]

    def describe(self) -> dict[str, list[Any]]:
        return {k: list(v) for k, v in zip(self.keys, self.values)}


def parse_grid(specs: Sequence[str]) -> Grid:
    """``["protocol=sync,realfast", "delay=0,4"]`` → a :class:`Grid` (one-line InputError on a bad spec)."""
    keys: list[str] = []
    values: list[tuple[Any, ...]] = []
    for spec in specs:
        key, eq, rest = str(spec).partition("=")
        key = key.strip().lower()
        if not eq:
            raise InputError(f"--grid '{spec}' is not key=values", hint="e.g. --grid delay=0,2,4,8")
        if key not in GRID_KEYS:
            raise InputError(f"--grid: unknown key '{key}'", hint=f"use {', '.join(GRID_KEYS)}")
        if key in keys:
            raise InputError(f"--grid {key} is given twice", hint=f"list every value once: {key}=a,b,c")
        texts = [t.strip() for t in rest.split(",")]
        if not rest.strip() or any(not t for t in texts):
            raise InputError(f"--grid {key}: empty value in '{spec}'", hint=f"e.g. --grid {key}=a,b")
        parsed = tuple(_value(key, t) for t in texts)
        if len(set(parsed)) != len(parsed):
            raise InputError(f"--grid {key}: a value is listed twice in '{spec}'")
        keys.append(key)
        values.append(parsed)
    if not keys:
        raise InputError("--grid needs at least one key=values", hint="e.g. --grid delay=0,2,4,8")
    return Grid(tuple(keys), tuple(values))


def point_label(point: dict[str, Any]) -> str:
    """``protocol=sync delay=4`` (the table's first column)."""
    return " ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in point.items())


def apply_point(base: EvalConfig, point: dict[str, Any]) -> EvalConfig:
    """``base`` with a grid point's settings (a point's ``delay`` replaces ``--delay-steps``)."""
    c = base
    for key, v in point.items():
        if key == "protocol":
            c = replace(c, protocol=v)
        elif key == "delay":
            c = replace(c, delay_steps=None, measure_delay=True) if v == "measured" else \
                replace(c, delay_steps=int(v), measure_delay=False)
        elif key == "horizon":
            c = replace(c, horizon_steps=int(v))
        elif key == "execute":
            c = replace(c, execute_steps=int(v))
        elif key == "samples":
            c = replace(c, n_samples=int(v))
        elif key == "temperature":
            c = replace(c, temperature=float(v))
    if base.video_dir:
        slug = "_".join(f"{k}-{v:g}" if isinstance(v, float) else f"{k}-{v}" for k, v in point.items())
        c = replace(c, video_dir=str(Path(base.video_dir) / slug))
    return c


@dataclass
class GridReport:
    """One :class:`~fasttok.sim.evaluate.EvalReport` per grid point, in :meth:`Grid.points` order."""

    grid: Grid
    points: list[dict[str, Any]]
    reports: list[EvalReport]
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self, with_rows: bool = False) -> dict[str, Any]:
        """``format``, ``kind``, ``grid`` {key: values}, ``points`` [{``point``, then a single eval's keys}]."""
        entries = []
        for point, report in zip(self.points, self.reports):
            doc = report.to_dict(with_rows=with_rows)
            for k in ("format", "kind"):
                doc.pop(k)
            entries.append({"point": dict(point), **doc})
        return {"format": REPORT_FORMAT, "kind": GRID_KIND, "grid": self.grid.describe(), **self.extra,
                "points": entries}


def grid_configs(base: EvalConfig, grid: Grid) -> list[EvalConfig]:
    """Every point's config, each checked before any work (the error names the point)."""
    configs = []
    for point in grid.points():
        c = apply_point(base, point)
        try:
            check_config(c)
        except FasttokError as exc:
            raise InputError(f"grid point {point_label(point)}: {exc.message}", hint=exc.hint) from None
        configs.append(c)
    return configs


def run_grid(base: EvalConfig, grid: Grid, engine: Any = None,
             on_episode: Callable[[int, int], None] | None = None) -> GridReport:
    """Evaluate every point of ``grid`` on ``base``'s tasks × seeds, run by ``engine`` (see :mod:`fasttok.sim.runs`)."""
    from fasttok.sim.runs import evaluate_configs

    configs = grid_configs(base, grid)
    return GridReport(grid, grid.points(), evaluate_configs(configs, engine, on_episode))
