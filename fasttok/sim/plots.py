"""PNG plots of an evaluation (matplotlib, Agg): success and progress per task, latency, queue length.

* ``success_progress.png``: per-task success rate with its 90 % interval and
  the progress rate, side by side;
* ``latency_hist.png``: the planner's latency per inference (ms), mean and
  p99 marked, with the control period for scale;
* ``queue_length.png``: the queue length per control step of the first
  episode, chunk arrivals and the perturbation marked;
* ``success_vs_delay.png`` (``eval --grid``): success rate against the
  delay, one line per protocol.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from fasttok.artifacts import write_bytes_atomic


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())
    return path


def write_plots(report: Any, out_dir: str | Path) -> list[Path]:
    """Write the three PNGs of ``report`` (an :class:`fasttok.sim.evaluate.EvalReport`) into ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    s = report.settings
    label = f"{s.get('planner')} · {s.get('protocol')} · m={s.get('horizon_steps')} · delay {s['delay']['rule']}"
    tasks = list(report.per_task)
    paths = []

    fig, ax = plt.subplots(figsize=(max(6.0, 0.7 * len(tasks) + 2), 3.6))
    x = np.arange(len(tasks))
    rate = np.array([report.per_task[t]["success_rate"] for t in tasks])
    ci = np.array([report.per_task[t]["success_ci90"] for t in tasks]).reshape(-1, 2)
    prog = np.array([report.per_task[t]["progress_rate"] for t in tasks])
    ax.bar(x - 0.2, rate, 0.4, yerr=[rate - ci[:, 0], ci[:, 1] - rate], capsize=3, color="#4c72b0",
           label="success rate (90 % CI)")
    ax.bar(x + 0.2, prog, 0.4, color="#55a868", label="progress rate")
    ax.set_xticks(x, tasks, rotation=35, ha="right", fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_title(label, fontsize=9)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    paths.append(_save(fig, out / "success_progress.png"))

    lat = np.array([v for r in report.rows for v in r.latencies_ms])
    fig, ax = plt.subplots(figsize=(7, 3.2))
    if lat.size:
        ax.hist(lat, bins=min(60, max(10, lat.size // 5)), color="#4c72b0")
        ax.axvline(lat.mean(), color="#55a868", linestyle=":", label=f"mean {lat.mean():.1f} ms")
        ax.axvline(np.quantile(lat, 0.99), color="#dd8452", linestyle="--", label=f"p99 {np.quantile(lat, 0.99):.1f} ms")
    ax.axvline(s["delay"]["period_s"] * 1000, color="#c44e52", label=f"control period {s['delay']['period_s'] * 1000:g} ms")
    ax.set_xlabel("latency per inference (ms, planner wall time)")
    ax.set_ylabel("inferences")
    ax.set_title(label, fontsize=9)
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "latency_hist.png"))

    tr = report.queue_trace or {"queue_len": [], "arrivals": [], "task": "", "seed": 0}
    fig, ax = plt.subplots(figsize=(8, 3.0))
    q = np.asarray(tr["queue_len"])
    ax.step(np.arange(q.size), q, where="post", color="#4c72b0", label="queue length (before the pop)")
    for i, a in enumerate(tr["arrivals"]):
        ax.axvline(a, color="#55a868", alpha=0.35, linewidth=0.8, label="chunk arrival" if i == 0 else None)
    if tr.get("perturbed_at") is not None:
        ax.axvline(tr["perturbed_at"], color="#c44e52", linewidth=1.5, label="perturbation")
    ax.set_xlabel("control step")
    ax.set_ylabel("actions queued")
    ax.set_title(f"{tr['task']} seed {tr['seed']} · {label}", fontsize=9)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    paths.append(_save(fig, out / "queue_length.png"))
    return paths


def _delay_of(report: Any) -> float:
    """A point's delay in steps: the fixed d, else the mean measured delay (0 when nothing was measured)."""
    fixed = report.settings["delay"]["fixed_steps"]
    if fixed is not None:
        return float(fixed)
    mean = report.overall["delay_steps"]["mean"]
    return 0.0 if mean is None else float(mean)


def write_grid_plot(grid: Any, out_dir: str | Path) -> Path:
    """``success_vs_delay.png``: success rate (90 % CI bars) against the delay d (steps), one line per
    protocol (per combination of the grid's other keys) — the method's main figure. ``grid``: a
    :class:`fasttok.sim.grid.GridReport`; a measured delay is placed at its mean."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    lines: dict[str, list[tuple[float, float, float, float]]] = {}
    for point, report in zip(grid.points, grid.reports):
        rest = {k: v for k, v in point.items() if k != "delay"}
        name = " ".join(f"{k}={v}" for k, v in rest.items()) or str(report.settings["protocol"])
        name = name.replace("protocol=", "")
        lo, hi = report.overall["success_ci90"]
        lines.setdefault(name, []).append((_delay_of(report), report.overall["success_rate"], lo, hi))
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for name, pts in lines.items():
        pts.sort()
        d, rate, lo, hi = (np.array(col) for col in zip(*pts))
        ax.errorbar(d, rate, yerr=[rate - lo, hi - rate], marker="o", capsize=3, label=name)
    first = grid.reports[0].settings
    n = first["episodes_per_task"] * len(first["tasks"])
    ax.set_xlabel("delay d (control steps of 12.5 ms)" if abs(first["fps"] - 80.0) < 1e-9
                  else "delay d (control steps)")
    ax.set_ylabel("success rate (90 % CI)")
    ax.set_ylim(-0.02, 1.05)
    ax.set_title(f"{first['planner']} · m={first['horizon_steps']} · {len(first['tasks'])} task(s) × "
                 f"{first['episodes_per_task']} seeds = {n} episodes per point", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, Path(out_dir) / "success_vs_delay.png")
