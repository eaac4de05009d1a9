"""Throughput and peak memory of the whole ``stats`` pipeline on 1M synthetic steps.

Writes a synthetic 8-d, 15 Hz log as an .npz (one array per episode), then runs
the same code path as ``fasttok stats`` (reader → exact quantile stats →
windows at stride 1 → encode → errors from the quantized coefficients) and prints chunks/s and the
peak resident memory (ru_maxrss) next to the size of the action data, so a
bounded-memory pipeline shows as a ratio well below the data size times the
windowing factor.

``--mcap`` writes the same kind of log as a ROS2 MCAP (``/robot/cmd``,
``std_msgs/msg/Float64MultiArray``, 15 Hz, 2 s gaps between episodes) and
reads it through the MCAP reader, whose topic columns spill to a temporary
memory-mapped file past 256 MiB (so a DROID-sized log, ≈ 27M steps, does not
need its 1.7 GB of actions in RAM).

Run: ``.venv/bin/python benchmarks/stats.py [--steps 1000000] [--horizon 400ms] [--mcap]``
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from fasttok.horizon import horizon_steps
from fasttok.normalize import compute_norm_stats
from fasttok.readers import open_source
from fasttok.stats import token_stats
from fasttok.testing.data import walk_episode
from fasttok.tokenizer import FastTokenizer


def synth(path: Path, steps: int, d: int = 8, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    eps, left = {}, steps
    i = 0
    while left > 0:
        t = int(min(left, rng.integers(150, 600)))
        x = walk_episode(rng, t, d, step=0.05)
        eps[f"episode_{i}"] = x
        left -= t
        i += 1
    np.savez(path, **eps, fps=np.array(15.0))


def synth_mcap(path: Path, steps: int, d: int = 8, seed: int = 0) -> None:
    from fasttok.testing.mcap_writer import write_mcap_ros2
    from fasttok.testing.rosbag_writer import LogMessage

    rng = np.random.default_rng(seed)

    def messages():
        t = 1_700_000_000_000_000_000
        x = np.zeros(d)
        for k in range(steps):
            if k and k % 400 == 0:
                t += 2_000_000_000
                x = np.zeros(d)
            t += 66_666_667
            x = x + rng.normal(0, 0.05, d)
            yield LogMessage("/robot/cmd", "std_msgs/msg/Float64MultiArray", t, {"data": x.copy()})

    write_mcap_ros2(path, messages())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--horizon", default="400ms")
    ap.add_argument("--mcap", action="store_true", help="read a synthetic ROS2 MCAP instead of an .npz")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if args.mcap:
            path = Path(tmp) / "synthetic.mcap"
            t_w = time.perf_counter()
            synth_mcap(path, args.steps)
            print(f"wrote {path.stat().st_size / 2**20:.0f} MiB MCAP in {time.perf_counter() - t_w:.1f} s")
        else:
            path = Path(tmp) / "synthetic.npz"
            synth(path, args.steps)
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        t0 = time.perf_counter()
        episodes = open_source(path)
        t_open = time.perf_counter() - t0
        norm = compute_norm_stats(episodes)
        t_norm = time.perf_counter() - t0 - t_open
        h = horizon_steps(args.horizon, episodes.fps)
        tok = FastTokenizer.load("fast-plus")
        t1 = time.perf_counter()
        res = token_stats(tok, episodes, h, norm=norm)
        t_stats = time.perf_counter() - t1
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    data_mb = args.steps * 8 * 8 / 2**20
    print(f"{args.steps} steps, {res.n_episodes} episodes, {res.n_chunks} chunks of {h} steps × 8 dims")
    print(f"open/read source: {t_open:.2f} s; normalization stats (exact quantiles): {t_norm:.2f} s")
    print(f"stats pipeline: {t_stats:.2f} s = {res.n_chunks / t_stats:,.0f} chunks/s "
          f"(mean {res.token_length['mean']:.1f} tokens, p99 {res.token_length['p99']}, MSE {res.mse:.2e})")
    print(f"peak RSS {rss:.0f} MiB (before the run {rss0:.0f} MiB); action data {data_mb:.0f} MiB; "
          f"all windows materialized would be {res.n_chunks * h * 8 * 8 / 2**20:.0f} MiB")


if __name__ == "__main__":
    main()
