"""Benchmark the wall-clock runner: does the robot ever pause while the server re-plans, at real control rates?

Run: ``.venv/bin/python benchmarks/realtime.py [--run RUN] [--seconds 10] [--fps 80,1000]``

A control loop paced at each ``--fps`` (a sleep to each period's deadline on
time.perf_counter; a spinning loop would hold the GIL the server needs) drives
:class:`fasttok.policy.realtime.RealtimeRunner` for ``--seconds`` with random
states in the statistics' range; the policy decodes as deployed (beam search
over 4 beams, exact constraints). Without ``--run`` it is a ``small`` policy
with random weights (FAST+, m = 8, d = 4), as in ``policy_decode.py``.
Beside it, the same number of ticks is counted for think-then-move (sync:
decode, hold the robot for the ticks the decode took, execute m actions open
loop), from the runner's own measured latencies. Prints per rate:

* held ticks (the robot paused: initial wait + underruns) of realfast and of
  sync, and their ratio (target: 0 for realfast while the measured delay
  d ≤ m);
* the measured delays d in control steps (median, max) against m: ``max d / m``
  ≤ 1 means every chunk landed in time; a rate whose m periods are shorter
  than a decode shows the late-chunk path instead (the robot holds until the
  chunk lands, which then runs whole; counted);
* the loop's own timing: ``step()`` call time (median, max, in µs; it shares
  a lock and the interpreter with the server) and periods overrun.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from policy_decode import synthetic_policy  # noqa: E402
from timing import Pacer, load_line  # noqa: E402

from fasttok.policy.policy import Policy  # noqa: E402
from fasttok.policy.realtime import RealtimeRunner  # noqa: E402


def run_loop(policy: Policy, fps: float, seconds: float, seed: int = 0) -> dict:
    """One paced run of the runner at ``fps`` for ``seconds``; counts and timings (see the module docstring)."""
    rng = np.random.default_rng(seed)
    st = policy.bundle.state_stats

    def state():
        return st.denormalize(rng.uniform(-1, 1, st.dim))[: policy.state_dim]

    period = 1.0 / fps
    n = max(1, int(round(seconds * fps)))
    call_us = []
    runner = RealtimeRunner(policy, "pick the puck", hold=lambda last: np.zeros(policy.action_dim))
    runner.start(state(), wait=True, timeout=60)
    pacer = Pacer(period)
    try:
        for _ in range(n):
            obs = state()
            t0 = time.perf_counter()
            runner.step(obs)
            call_us.append((time.perf_counter() - t0) * 1e6)
            pacer.wait()
    finally:
        runner.close()
    s = runner.stats()
    m = policy.horizon_steps
    # think-then-move over the same ticks: each cycle holds ceil(latency / period) ticks, then executes m
    lat = np.asarray(s.latencies_ms) / 1000.0
    held_sync, ticks, i = 0, 0, 0
    while ticks < n:
        h = math.ceil(lat[i % len(lat)] / period)
        held_sync += min(h, n - ticks)
        ticks += h + m
        i += 1
    return dict(ticks=s.ticks, held=s.initial_wait_ticks + s.underruns, held_sync=held_sync, inferences=s.inferences,
                late=s.late_chunks, failures=s.decode_failures, restarts=s.restarts, delays=np.asarray(s.delays),
                lat_ms=np.asarray(s.latencies_ms), call_us=np.asarray(call_us), overruns=pacer.overruns, m=m)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", type=Path, help="a trained RUN (default: a random-weight small policy built here)")
    ap.add_argument("--seconds", type=float, default=10.0, help="wall seconds per rate")
    ap.add_argument("--fps", default="80,1000", help="control rates in Hz, comma-separated")
    ap.add_argument("--B", type=int, default=24, help="token budget of the synthetic policy")
    args = ap.parse_args()
    policy = Policy.load(args.run) if args.run else synthetic_policy("small", args.B, n=4, temperature=0.0)
    policy.warmup()
    warnings.simplefilter("ignore", RuntimeWarning)  # late chunks are counted below
    print(load_line())
    print(f"policy: {'random-weight small' if not args.run else args.run}, m = {policy.horizon_steps}, "
          f"d = {policy.action_dim}, B = {policy.B}, decoding {policy.decoding['decoding']}")
    for fps in (float(f) for f in args.fps.split(",")):
        r = run_loop(policy, fps, args.seconds)
        d, m = r["delays"], r["m"]
        ratio = r["held"] / r["held_sync"] if r["held_sync"] else float("nan")
        print(f"{fps:g} Hz ({1000 / fps:g} ms period, m = {m} periods = {1000 * m / fps:g} ms), {r['ticks']} ticks, "
              f"{r['inferences']} decodes (latency median {np.median(r['lat_ms']):.2f}, max {r['lat_ms'].max():.2f} ms):")
        print(f"   held ticks: realfast {r['held']}, think-then-move {r['held_sync']}, ratio {ratio:.3f}")
        print(f"   measured delay d: median {np.median(d):g}, max {d.max()} steps; max d / m {d.max() / m:.3f} "
              f"({'every chunk in time' if d.max() <= m else str(r['late']) + ' late chunk(s), run whole after the robot held'}); "
              f"{r['failures']} failed decodes, {r['restarts']} restarts")
        print(f"   loop: step() median {np.median(r['call_us']):.0f} µs, max {r['call_us'].max():.0f} µs; "
              f"{r['overruns']} of {r['ticks']} periods overrun")
    print(load_line())


if __name__ == "__main__":
    main()
