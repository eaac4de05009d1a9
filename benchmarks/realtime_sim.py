"""The wall-clock runner on Meta-World: a trained RUN driven by RealtimeRunner at the simulator's 80 Hz, in real time.

Run: ``.venv/bin/python benchmarks/realtime_sim.py RUN --tasks reach-v3,push-v3 [--episodes 10] [--seed 1000]``

Each episode resets a task to the layout of its seed, starts a
:class:`fasttok.policy.realtime.RealtimeRunner` on the first observation
(``wait=True``: the first chunk is queued before the robot moves), then steps
the simulator once per control period of wall time (a sleep to each
deadline) with the action the runner pops; the server thread re-plans
meanwhile, so the delay of every chunk is whatever the decode really took.
Side by side, on the same layouts and policy, it runs ``fasttok eval``'s
realfast protocol on the simulated clock with the delay *measured* from each
decode's latency (``DelayModel(fixed_steps=None)``), the prediction the
runner should bear out. Prints per task the successes of both and their
ratio (target ≈ 1: the simulated clock predicts the real one), and for the
runner the held ticks (initial wait must be 0, underruns 0 while d ≤ m), the
measured delays against m, and the periods the loop overran.

``--over-tcp`` runs the wall-clock side against ``fasttok serve RUN`` in a
child process through :class:`fasttok.policy.remote.RemotePolicy` (loopback),
as a robot whose decodes run on another machine would: its delays then
include the transport.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from timing import Pacer, load_line  # noqa: E402

from fasttok.policy.policy import Policy  # noqa: E402
from fasttok.policy.realtime import RealtimeRunner  # noqa: E402
from fasttok.policy.remote import RemotePolicy  # noqa: E402
from fasttok.sim.env import SimTask, noop_action, resolve_tasks  # noqa: E402
from fasttok.sim.planners import PolicyPlanner  # noqa: E402
from fasttok.sim.protocols import DelayModel, ProtocolConfig, run_episode  # noqa: E402


def wall_clock_episode(policy: Any, sim: SimTask, seed: int) -> dict:
    """One episode in real time under the runner: success, steps, the runner's counts, overrun periods."""
    sim.reset(seed)
    runner = RealtimeRunner(policy, sim.instruction, hold=noop_action)
    runner.start(sim.obs, wait=True, timeout=60)
    success, pacer = False, Pacer(sim.dt)
    try:
        for _ in range(sim.max_steps):
            _, success = sim.step(runner.step(sim.obs))
            if success:
                break
            pacer.wait()
    finally:
        runner.close()
    return dict(success=success, steps=sim.t, stats=runner.stats(), overruns=pacer.overruns)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path, help="a trained realfast RUN (fasttok finetune)")
    ap.add_argument("--tasks", required=True, help="comma-separated Meta-World tasks, e.g. reach-v3,push-v3")
    ap.add_argument("--episodes", type=int, default=10, help="layouts per task (seeds --seed, --seed + 1, ...)")
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--over-tcp", action="store_true", help="the wall-clock side through fasttok serve (loopback)")
    args = ap.parse_args()
    policy = Policy.load(args.run)
    policy.warmup()
    planner = PolicyPlanner(policy)
    m = policy.horizon_steps
    child = None
    wall_policy: Any = policy
    if args.over_tcp:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "cli")])}
        child = subprocess.Popen([sys.executable, "-m", "fasttok_cli.app", "-q", "serve", str(args.run), "--port", "0",
                                  "--json"], stdout=subprocess.PIPE, text=True, env=env)
        assert child.stdout is not None
        text = ""
        while not text.endswith("}\n"):
            line = child.stdout.readline()
            if not line:
                raise SystemExit("fasttok serve stopped before it listened")
            text += line
        facts = json.loads(text)
        wall_policy = RemotePolicy((facts["host"], facts["port"]), tokenizer_sha256=policy.tokenizer.sha256)
    print(load_line())
    print(f"run {args.run}: m = {m}, B = {policy.B}, decoding {policy.decoding['decoding']}; wall-clock side "
          + ("over TCP (fasttok serve, loopback)" if args.over_tcp else "in process"))
    try:
        _compare(args, policy, wall_policy, planner, m)
    finally:
        if child is not None:
            wall_policy.close()
            child.terminate()
            child.wait(timeout=30)


def _compare(args: argparse.Namespace, policy: Policy, wall_policy: Any, planner: PolicyPlanner, m: int) -> None:
    totals = np.zeros(2, int)
    for task in resolve_tasks(args.tasks):
        sim = SimTask(task)
        cfg = ProtocolConfig("realfast", delay=DelayModel(fixed_steps=None, period_s=sim.dt))
        wall, simulated, delays, held, waits, over, late, ticks = 0, 0, [], 0, 0, 0, 0, 0
        for seed in range(args.seed, args.seed + args.episodes):
            ep = wall_clock_episode(wall_policy, sim, seed)
            s = ep["stats"]
            wall += ep["success"]
            delays += s.delays
            held += s.underruns
            waits += s.initial_wait_ticks
            late += s.late_chunks
            over += ep["overruns"]
            ticks += s.ticks
            sim.reset(seed)
            simulated += run_episode(sim, planner, sim.instruction, cfg).success
        sim.close()
        totals += (wall, simulated)
        d = np.asarray(delays)
        ratio = wall / simulated if simulated else float("nan")
        print(f"{task}: wall clock {wall}/{args.episodes}, simulated clock (measured delay) {simulated}/{args.episodes}, "
              f"ratio {ratio:.3f}; runner: {ticks} ticks, initial wait {waits}, underruns {held}, {len(d)} decodes, "
              f"delay d median {np.median(d):g}, max {d.max()} steps (max d / m {d.max() / m:.3f}), {late} late; "
              f"{over} periods overrun")
    ratio = totals[0] / totals[1] if totals[1] else float("nan")
    print(f"all: wall clock {totals[0]}, simulated clock {totals[1]}, ratio {ratio:.3f}")
    print(load_line())


if __name__ == "__main__":
    main()
