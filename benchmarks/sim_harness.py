#!/usr/bin/env python
"""Harness cost: ``fasttok.sim.evaluate.main`` vs the same expert rollouts written by hand.

Both run the scripted expert under ``sync`` at delay 0 with s = m = ``--horizon``
steps on the same tasks and layout seeds, each chunk planned by rolling the
expert forward in a copy of the simulator state (the planning is in both):

* by hand: build each task's env once; per seed reset, then plan a chunk,
  execute it, repeat until success or the step limit;
* harness: ``main(EvalConfig(planner="expert", protocol="sync", delay_steps=0))``,
  which adds the protocol loop, the bookkeeping (queue trace, latencies,
  pauses), the metrics and the report.

The two must take the same steps (checked). Runs alternate, best of
``--repeats``; the ratio harness / by hand (target ≤ 1.10) is taken on this
process's CPU time (``time.process_time``), which a shared machine's other
load does not inflate; wall times are printed beside it.
Run: ``.venv/bin/python benchmarks/sim_harness.py [--tasks reach-v3,push-v3,pick-place-v3] [--episodes 5]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fasttok.sim.env import SimTask  # noqa: E402
from fasttok.sim.evaluate import EvalConfig, main  # noqa: E402
from fasttok.sim.experts import Expert  # noqa: E402


def by_hand(tasks: list[str], episodes: int, seed: int, m: int, max_steps: int) -> list[int]:
    steps = []
    for task in tasks:
        sim = SimTask(task, max_steps=max_steps)
        expert = Expert(task)
        for i in range(episodes):
            sim.reset(seed + i)
            done = False
            while not done and sim.t < max_steps:
                for a in expert.plan(sim, m):
                    _, done = sim.step(a)
                    if done or sim.t >= max_steps:
                        break
            steps.append(sim.t)
        sim.close()
    return steps


def harness(tasks: list[str], episodes: int, seed: int, m: int, max_steps: int) -> list[int]:
    cfg = EvalConfig(planner="expert", protocol="sync", tasks=tuple(tasks), episodes=episodes, seed=seed,
                     horizon_steps=m, delay_steps=0, max_steps=max_steps)
    return [r.steps for r in main(cfg).rows]


def main_cli() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="reach-v3,push-v3,pick-place-v3")
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--horizon", type=int, default=8, help="m = s in control steps")
    ap.add_argument("--max-steps", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    tasks = args.tasks.split(",")
    times: dict[str, list[float]] = {"by hand": [], "harness": []}
    walls: dict[str, list[float]] = {"by hand": [], "harness": []}
    steps = {}
    for _ in range(args.repeats):
        for name, fn in (("by hand", by_hand), ("harness", harness)):
            c0, t0 = time.process_time(), time.perf_counter()
            steps[name] = fn(tasks, args.episodes, args.seed, args.horizon, args.max_steps)
            times[name].append(time.process_time() - c0)
            walls[name].append(time.perf_counter() - t0)
    if steps["by hand"] != steps["harness"]:
        raise SystemExit(f"the two runs took different steps: {steps['by hand']} vs {steps['harness']}")
    total = sum(steps["harness"])
    for name, ts in times.items():
        print(f"{name:8s}: best {min(ts):.3f} s CPU, {min(walls[name]):.3f} s wall of {args.repeats} "
              f"({total / min(ts):,.0f} steps/s CPU, {total} steps executed, planning rollouts extra)")
    ratio = min(times["harness"]) / min(times["by hand"])
    print(f"ratio harness / by hand: {ratio:.3f} (target <= 1.10)")


if __name__ == "__main__":
    main_cli()
