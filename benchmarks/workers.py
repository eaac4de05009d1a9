"""``fasttok stats --workers 2`` against ``--workers 1`` on one synthetic source: wall seconds and their ratio.

Writes a synthetic 8-d, 15 Hz .npz (``actions``, ``episode_ends``, ``fps``;
episodes of 200–500 steps, smooth random walks) once under the temp dir, then
runs the CLI (``stats SOURCE --horizon 400ms --json``) with each worker count,
checks that the JSON results are identical apart from the ``engine`` key, and
prints seconds per run and ``ratio = t(workers 2) / t(workers 1)`` (target ≤
0.8 on 2 cores). The process start and the per-worker reopening of the source
are included; they are why the default stays 1 for small sources.

The timing is only as good as the machine is idle: on a shared machine other
processes take cores from the workers, so report the load next to the ratio.

Run: ``.venv/bin/python benchmarks/workers.py [--steps 600000] [--workers 1,2]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def synth(path: Path, steps: int, d: int = 8, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    lengths = []
    while sum(lengths) < steps:
        lengths.append(int(rng.integers(200, 500)))
    lengths[-1] -= sum(lengths) - steps
    actions = np.cumsum(rng.standard_normal((steps, d)) * 0.05, axis=0)
    np.savez(path, actions=actions, episode_ends=np.cumsum(lengths), fps=np.array(15.0))


def run(source: Path, workers: int, horizon: str) -> tuple[float, dict]:
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{ROOT / 'cli'}"}
    cmd = [sys.executable, "-m", "fasttok_cli.app", "stats", str(source), "--horizon", horizon, "--json",
           "--workers", str(workers)]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return time.perf_counter() - t0, json.loads(out.stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=600_000)
    ap.add_argument("--horizon", default="400ms")
    ap.add_argument("--workers", default="1,2")
    args = ap.parse_args()
    counts = [int(w) for w in args.workers.split(",")]
    source = Path(tempfile.gettempdir()) / f"fasttok-bench-workers-{args.steps}.npz"
    if not source.exists():
        synth(source, args.steps)
    print(f"source {source}: {args.steps} steps × 8 dims, 15 Hz; {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f} (a shared machine slows the workers)")
    times, ref = {}, None
    for w in counts:
        times[w], res = run(source, w, args.horizon)
        res.pop("engine", None)
        if ref is None:
            ref = res
        elif res != ref:
            raise SystemExit(f"--workers {w} gave other results than --workers {counts[0]}")
        print(f"--workers {w}: {times[w]:.2f} s ({res['results'][0]['n_chunks']} chunks)")
    for w in counts[1:]:
        print(f"ratio workers {w} / workers {counts[0]}: {times[w] / times[counts[0]]:.2f}")


if __name__ == "__main__":
    main()
