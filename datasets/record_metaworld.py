#!/usr/bin/env python
"""Record Meta-World v3 expert demonstrations and write them in every format fasttok reads.

Per task, ``--episodes`` seeded episodes (episode i uses seed ``--seed + i``
for its layout) of the scripted expert (``metaworld.policies.ENV_POLICY_MAP``)
at 80 Hz (dt 0.0125 s). The recorded action is the expert's action clipped to
[-1, 1] — what the env executes and what a policy should learn. With
``--noise σ`` the env executes clip(expert + N(0, σ²)) (DART-style state
perturbation) while the label stays the clean clipped expert action. An
episode stops 5 steps after the first success, or at 500 steps.

Outputs under ``--out`` (one file/directory per task; episodes follow each
other with a 2 s gap so the readers' gap splitter recovers them):

* ``mcap-ros2/<task>.mcap``  ROS2 CDR, ros2msg schemas: ``/robot/cmd``
  (``fasttok_msgs/msg/EefDelta``: header + float64[3] delta + float64 gripper,
  80 Hz), ``/joint_states`` (sensor_msgs/JointState of the hand xyz + gripper
  from the observation, 80 Hz), ``/robot/state`` (std_msgs/Float64MultiArray,
  the 39-d observation, 40 Hz), ``/rosout`` (std_msgs/String, 1 Hz).
  Header stamps carry ±0.1 ms jitter, log times 0.8–1.2 ms latency.
* ``mcap-json/<task>.mcap``, ``mcap-protobuf/<task>.mcap``: the same messages.
* ``rosbag2/<task>/`` (mcap storage) and ``rosbag1/<task>.bag``.
* ``npz/<task>.npz`` and, when ``fasttok.writers.lerobot`` is available,
  ``lerobot/<task>/`` (LeRobot v3.0).

This is a script, not library code: it imports metaworld/mujoco.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fasttok.testing.rosbag_writer import LogMessage, sorted_by_time, write_rosbag1, write_rosbag2  # noqa: E402

DT_S = 0.0125
MAX_STEPS = 500
EXTRA_STEPS_AFTER_SUCCESS = 5
GAP_S = 2.0
FORMATS = ("mcap-ros2", "mcap-json", "mcap-protobuf", "rosbag2", "rosbag1", "npz", "lerobot")


def record_task(name: str, n_episodes: int, seed: int, noise: float) -> list[dict[str, np.ndarray]]:
    """Episodes of one task: [{"actions": (T, 4), "obs": (T, 39)}] (obs before each action)."""
    import metaworld
    from metaworld.policies import ENV_POLICY_MAP

    env = metaworld.ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[name + "-goal-observable"](seed=seed)
    env._freeze_rand_vec = False
    env.seeded_rand_vec = True
    policy = ENV_POLICY_MAP[name]()
    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(n_episodes):
        env.seed(seed + i)
        obs, _ = env.reset()
        actions, observations = [], []
        success_at = None
        for t in range(MAX_STEPS):
            label = np.clip(policy.get_action(obs), -1.0, 1.0)
            executed = label if noise <= 0 else np.clip(label + noise * rng.standard_normal(4), -1.0, 1.0)
            observations.append(np.asarray(obs, dtype=np.float64))
            actions.append(label.astype(np.float64))
            obs, _reward, terminated, truncated, info = env.step(executed)
            if success_at is None and info.get("success", 0.0) > 0.5:
                success_at = t
            if success_at is not None and t >= success_at + EXTRA_STEPS_AFTER_SUCCESS:
                break
            if terminated or truncated:
                break
        episodes.append({"actions": np.stack(actions), "obs": np.stack(observations),
                         "success": success_at is not None})
        print(f"  {name} episode {i}: {len(actions)} steps, success={success_at is not None}", file=sys.stderr)
    env.close()
    return episodes


def to_messages(episodes: list[dict[str, np.ndarray]], seed: int) -> list[LogMessage]:
    """The ROS-style messages of one task's episodes (see the module docstring for topics and rates)."""
    rng = np.random.default_rng(10_000 + seed)
    msgs: list[LogMessage] = []
    t0_ns = 1_700_000_000_000_000_000
    step_ns = int(round(DT_S * 1e9))
    for e, ep in enumerate(episodes):
        T = len(ep["actions"])
        for k in range(T):
            stamp = t0_ns + k * step_ns + int(rng.uniform(-1e5, 1e5))
            log = stamp + int(rng.uniform(0.8e6, 1.2e6))
            header = {"stamp": {"sec": stamp // 1_000_000_000, "nanosec": stamp % 1_000_000_000}, "frame_id": "base"}
            a = ep["actions"][k]
            o = ep["obs"][k]
            msgs.append(LogMessage("/robot/cmd", "fasttok_msgs/msg/EefDelta", log,
                                   {"header": header, "delta": a[:3].tolist(), "gripper": float(a[3])}))
            msgs.append(LogMessage("/joint_states", "sensor_msgs/msg/JointState", log + 150_000,
                                   {"header": header, "name": ["hand_x", "hand_y", "hand_z", "gripper"],
                                    "position": o[:4].tolist(), "velocity": [], "effort": []}))
            if k % 2 == 0:
                msgs.append(LogMessage("/robot/state", "std_msgs/msg/Float64MultiArray", log + 300_000,
                                       {"data": o.tolist()}))
            if k % 80 == 0:
                msgs.append(LogMessage("/rosout", "std_msgs/msg/String", log + 450_000,
                                       {"data": f"episode {e} step {k}"}))
        t0_ns += T * step_ns + int(GAP_S * 1e9)
    return sorted_by_time(msgs)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, type=Path, help="output directory")
    p.add_argument("--tasks", default="reach-v3,push-v3,pick-place-v3", help="comma-separated Meta-World v3 tasks")
    p.add_argument("--episodes", type=int, default=4, help="episodes per task")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode (episode i: seed + i)")
    p.add_argument("--noise", type=float, default=0.1, help="std of the executed-action noise (0: none)")
    p.add_argument("--formats", default=",".join(FORMATS), help=f"comma-separated subset of {','.join(FORMATS)}")
    args = p.parse_args(argv)

    from fasttok.episodes import from_arrays
    from fasttok.testing.mcap_writer import write_mcap_json, write_mcap_protobuf, write_mcap_ros2

    formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    unknown = sorted(set(formats) - set(FORMATS))
    if unknown:
        p.error(f"unknown formats {unknown}")
    out: Path = args.out
    for name in [t.strip() for t in args.tasks.split(",") if t.strip()]:
        eps = record_task(name, args.episodes, args.seed, args.noise)
        msgs = to_messages(eps, args.seed)
        writers = {
            "mcap-ros2": lambda d: write_mcap_ros2(d / f"{name}.mcap", msgs),
            "mcap-json": lambda d: write_mcap_json(d / f"{name}.mcap", msgs),
            "mcap-protobuf": lambda d: write_mcap_protobuf(d / f"{name}.mcap", msgs),
            "rosbag2": lambda d: write_rosbag2(d / name, msgs, storage="mcap"),
            "rosbag1": lambda d: write_rosbag1(d / f"{name}.bag", msgs),
        }
        episodes = from_arrays([e["actions"] for e in eps], source=f"metaworld:{name}", fps=1.0 / DT_S,
                               fps_source="Meta-World dt 0.0125 s",
                               dim_names=["dx", "dy", "dz", "gripper"], format="metaworld",
                               tasks=[name] * len(eps))
        for fmt in formats:
            d = out / fmt
            d.mkdir(parents=True, exist_ok=True)
            if fmt in writers:
                writers[fmt](d)
            elif fmt == "npz":
                from fasttok.writers.npz import write_npz

                write_npz(episodes, d / f"{name}.npz")
            elif fmt == "lerobot":
                try:
                    from fasttok.writers.lerobot import write_lerobot
                except ImportError:
                    print("  fasttok.writers.lerobot not available: skipping LeRobot output", file=sys.stderr)
                    continue
                write_lerobot(episodes, d / name, task=name, robot_type="sawyer")
        print(f"{name}: {len(eps)} episodes, {sum(len(e['actions']) for e in eps)} steps, "
              f"{len(msgs)} messages", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
