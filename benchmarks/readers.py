#!/usr/bin/env python
"""Reader throughput: fasttok's log readers vs the bare library loop on the same file.

Generates a synthetic log of ``--messages`` action messages (``/robot/cmd``,
``fasttok_msgs/msg/EefDelta`` at 80 Hz, episodes of 400 steps separated by 2 s)
in a temporary directory, writes it in every log format, and times

* fasttok: ``open_source(path)`` + iterating every episode (decode, flatten,
  timing, gap split), and
* the bare loop: ``mcap`` ``iter_decoded_messages`` with the format's decoder
  factory (ros2msg, protobuf), ``iter_messages`` + ``json.loads`` (JSON),
  ``iter_messages`` + rosbags ``deserialize_cdr`` (ros2idl, which
  mcap-ros2-support cannot decode), ``AnyReader`` + ``deserialize`` (bags).

Prints messages/s for both and the time ratio fasttok / bare (target ≤ 1.5).
Run: ``.venv/bin/python benchmarks/readers.py [--messages 100000]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from timing import best_of  # noqa: E402 - the benchmarks' one timing loop

from fasttok.readers import open_source  # noqa: E402
from fasttok.testing.mcap_writer import write_mcap_json, write_mcap_protobuf, write_mcap_ros2  # noqa: E402
from fasttok.testing.rosbag_writer import LogMessage, write_rosbag1, write_rosbag2  # noqa: E402

TOPIC = "/robot/cmd"


def synthetic(n: int) -> list[LogMessage]:
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, size=(n, 4))
    msgs = []
    t = 1_700_000_000_000_000_000
    for k in range(n):
        if k and k % 400 == 0:
            t += 2_000_000_000
        t += 12_500_000
        hdr = {"stamp": {"sec": t // 1_000_000_000, "nanosec": t % 1_000_000_000}, "frame_id": "base"}
        msgs.append(LogMessage(TOPIC, "fasttok_msgs/msg/EefDelta", t + 1_000_000,
                               {"header": hdr, "delta": acts[k, :3], "gripper": float(acts[k, 3])}))
    return msgs


def bare_mcap(path: Path, kind: str) -> int:
    from mcap.reader import make_reader

    n = 0
    with open(path, "rb") as fh:
        if kind == "ros2msg":
            from mcap_ros2.decoder import DecoderFactory

            for _ in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[TOPIC]):
                n += 1
        elif kind == "protobuf":
            from mcap_protobuf.decoder import DecoderFactory

            for _ in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[TOPIC]):
                n += 1
        elif kind == "json":
            for _s, _c, m in make_reader(fh).iter_messages(topics=[TOPIC]):
                json.loads(m.data)
                n += 1
        else:  # ros2idl: rosbags typestore from the schema
            from rosbags.typesys import Stores, get_types_from_idl, get_typestore

            reader = make_reader(fh)
            ts = None
            for schema, _c, m in reader.iter_messages(topics=[TOPIC]):
                if ts is None:
                    ts = get_typestore(Stores.EMPTY)
                    sep = "=" * 80 + "\n"
                    for sec in schema.data.decode().split(sep)[1:]:
                        ts.register(get_types_from_idl(sec.split("\n", 1)[1]))
                ts.deserialize_cdr(m.data, schema.name)
                n += 1
    return n


def bare_rosbags(path: Path) -> int:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    n = 0
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [c for c in reader.connections if c.topic == TOPIC]
        for conn, _t, raw in reader.messages(connections=conns):
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return n


def fasttok_read(path: Path) -> int:
    eps = open_source(path)
    return sum(len(a) for a in eps)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="fasttok reader throughput vs the bare library loops")
    p.add_argument("--messages", type=int, default=100_000)
    p.add_argument("--repeat", type=int, default=3, help="best of this many runs (fasttok and bare alternate)")
    args = p.parse_args(argv)
    msgs = synthetic(args.messages)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        t0 = time.perf_counter()
        files = {
            "mcap ros2msg": (write_mcap_ros2(d / "msg.mcap", msgs), lambda p: bare_mcap(p, "ros2msg")),
            "mcap ros2idl": (write_mcap_ros2(d / "idl.mcap", msgs, schema_encoding="ros2idl"),
                             lambda p: bare_mcap(p, "ros2idl")),
            "mcap json": (write_mcap_json(d / "json.mcap", msgs), lambda p: bare_mcap(p, "json")),
            "mcap protobuf": (write_mcap_protobuf(d / "pb.mcap", msgs), lambda p: bare_mcap(p, "protobuf")),
            "rosbag2 sqlite3": (write_rosbag2(d / "sq", msgs, storage="sqlite3"), bare_rosbags),
            "rosbag2 mcap": (write_rosbag2(d / "r2m", msgs, storage="mcap"), bare_rosbags),
            "ros1 bag": (write_rosbag1(d / "log.bag", msgs), bare_rosbags),
        }
        print(f"wrote {len(files)} logs of {args.messages} messages in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr)
        print(f"{'format':<16} {'fasttok msg/s':>14} {'bare msg/s':>12} {'time ratio':>11}  bare loop (ratio = fasttok time / bare time; target ≤ 1.5)")
        for name, (path, bare) in files.items():
            tf = tb = float("inf")
            for _ in range(args.repeat):  # alternate, so load and cache effects hit both alike
                t, nf = best_of(lambda path=path: fasttok_read(path), 1)
                tf = min(tf, t)
                t, nb = best_of(lambda bare=bare, path=path: bare(path), 1)
                tb = min(tb, t)
            assert nf == nb == args.messages, (name, nf, nb)
            what = {"mcap ros2msg": "iter_decoded_messages + mcap_ros2 DecoderFactory",
                    "mcap protobuf": "iter_decoded_messages + mcap_protobuf DecoderFactory",
                    "mcap json": "iter_messages + json.loads",
                    "mcap ros2idl": "iter_messages + rosbags deserialize_cdr"}.get(name, "AnyReader + deserialize")
            print(f"{name:<16} {nf / tf:>14,.0f} {nb / tb:>12,.0f} {tf / tb:>11.2f}  {what}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
