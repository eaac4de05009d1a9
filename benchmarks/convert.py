"""``fasttok convert SOURCE -o DIR --workers N``: what planning the files costs, and the end-to-end seconds.

``--workers N`` cuts the LeRobot data files into N runs before any worker
starts, which needs each episode's length and task. They come from what the
reader found when it opened the source (``Episodes.episode_lengths``: npz
``episode_ends``, LeRobot's and parquet's open pass); before, a pass over
every row found them. This prints, best of 3 in one process, the plan from
the reader against that pass (its cost is what was saved), then the wall
seconds of ``convert --workers 1`` and ``--workers N`` (CLI subprocesses,
output checked byte-identical), with the load average: on a shared machine
timings are only indicative.

Run: ``.venv/bin/python benchmarks/convert.py [SOURCE] [--steps 2700000] [--workers 2]``
(no SOURCE: a synthetic 8-d, 15 Hz ``.npz`` of ``--steps`` steps, written once under the temp dir).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "cli"), str(ROOT / "benchmarks")]

from timing import best_of  # noqa: E402 - the benchmarks' one timing loop, found through sys.path above


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source", nargs="?", type=Path)
    ap.add_argument("--steps", type=int, default=2_700_000)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    from fasttok.readers import open_source
    from fasttok.writers.lerobot import _episode_records, planned_episodes
    from fasttok.writers.lerobot_parallel import _read_plan

    src = a.source
    if src is None:
        from workers import synth

        src = Path(tempfile.gettempdir()) / f"fasttok-bench-convert-{a.steps}.npz"
        if not src.exists():
            synth(src, a.steps)
    episodes = open_source(src)
    t_meta, plan = best_of(lambda: planned_episodes(episodes, None))
    t_rows, old = best_of(lambda: _read_plan(_episode_records(episodes, None)[0]))
    assert plan == old, "the plan from the reader differs from the pass over the rows"
    print(f"source {src}: {episodes.n_episodes} episodes, {episodes.n_steps} steps")
    print(f"plan from the reader {t_meta * 1e3:.2f} ms; a pass over the rows (before) {t_rows * 1e3:.1f} ms")
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{ROOT / 'cli'}"}
    outs, secs = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for w in (1, a.workers):
            out = Path(tmp) / f"w{w}"
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "fasttok_cli.app", "-q", "convert", str(src), "-o", str(out),
                            "--workers", str(w)], check=True, env=env)
            secs[w] = time.perf_counter() - t
            outs[w] = _files(out)
            shutil.rmtree(out)
    assert outs[1] == outs[a.workers], "the outputs differ"
    print(f"convert --workers 1: {secs[1]:.2f} s; --workers {a.workers}: {secs[a.workers]:.2f} s; "
          f"ratio {secs[a.workers] / secs[1]:.2f}; byte-identical")
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
