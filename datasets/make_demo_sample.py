"""Write ``datasets/samples/metaworld-demo.npz``: the bundled sample ``make demo`` runs on.

Meta-World v3 expert demonstrations (clipped actions, 80 Hz, 4-d: dx, dy, dz,
gripper) of tasks whose episodes are long enough for 1 s (80-step) chunks, so
that ``fasttok re-horizon`` can compare 1 s and 400 ms on the same data.

    .venv/bin/python datasets/make_demo_sample.py            # the committed file
    .venv/bin/python datasets/make_demo_sample.py --episodes 20 --out /tmp/more.npz
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from record_metaworld import record_task  # noqa: E402

TASKS = ["assembly-v3", "basketball-v3", "box-close-v3", "pick-place-wall-v3", "stick-pull-v3",
         "disassemble-v3", "shelf-place-v3", "peg-insert-side-v3"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "samples" / "metaworld-demo.npz")
    ap.add_argument("--episodes", type=int, default=8, help="episodes per task")
    ap.add_argument("--seed", type=int, default=100)
    args = ap.parse_args()
    actions, ends, tasks = [], [], []
    for t_i, task in enumerate(TASKS):
        for ep in record_task(task, args.episodes, args.seed + 1000 * t_i, noise=0.0):
            if not ep["success"]:
                continue
            actions.append(ep["actions"])
            ends.append(sum(len(a) for a in actions))
            tasks.append(task)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        args.out, actions=np.concatenate(actions).astype(np.float32), episode_ends=np.array(ends),
        fps=np.array(80.0), dim_names=np.array(["dx", "dy", "dz", "gripper"]), tasks=np.array(tasks),
    )
    lengths = np.diff(np.r_[0, ends])
    print(f"wrote {args.out}: {len(ends)} episodes, {lengths.sum()} steps, lengths {lengths.min()}–{lengths.max()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
