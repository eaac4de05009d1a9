"""Several publishers on one topic, and re-sent duplicates.

A teleop node at 50 Hz and a safety node at 10 Hz share /cmd_vel (TwistStamped); the safety node stamps
its messages with the 30 ms old reading it reacted to, so header stamps go back. MCAP (ROS2) records no
publisher: the reader warns with the numbers. A ROS1 bag records each publisher as a connection's
callerid: the reader lists them and --publisher selects one. Logs are written with the real writers.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_readers_mcap import T0, _header

from fasttok.errors import SourceError
from fasttok.readers import open_source
from fasttok.readers.streams import interleave_evidence, resent_duplicates
from fasttok.testing.mcap_writer import write_mcap_ros2
from fasttok.testing.rosbag_writer import LogMessage, sorted_by_time, write_rosbag1, write_rosbag2

MS = 1_000_000
N_TELEOP, N_SAFETY = 200, 40  # 4 s at 50 Hz, 4 s at 10 Hz


def _twist(t_log: int, t_stamp: int, vx: float, publisher: str) -> LogMessage:
    return LogMessage("/cmd_vel", "geometry_msgs/msg/TwistStamped", t_log,
                      {"header": _header(t_stamp), "twist": {"linear": {"x": vx}, "angular": {"z": 0.1}}},
                      publisher=publisher)


def two_publishers() -> list[LogMessage]:
    msgs = [_twist(T0 + k * 20 * MS, T0 + k * 20 * MS, 0.5 + 0.001 * k, "/teleop") for k in range(N_TELEOP)]
    msgs += [_twist(T0 + 7 * MS + k * 100 * MS, T0 + 7 * MS + k * 100 * MS - 30 * MS, 0.0, "/safety_node")
             for k in range(N_SAFETY)]
    return sorted_by_time(msgs)


def test_two_publishers_on_mcap_warned_with_the_numbers(tmp_path: Path):
    eps = open_source(write_mcap_ros2(tmp_path / "cmd_vel.mcap", two_publishers()))
    (warning,) = [w for w in eps.warnings if "interleaved" in w]
    assert "topic /cmd_vel holds interleaved message streams" in warning
    assert f"header stamps go back {N_SAFETY} time(s) in log-time order" in warning
    assert "median inter-arrival time is 20.0 ms (50 Hz)" in warning
    assert f"{N_SAFETY} of {N_TELEOP + N_SAFETY} messages fall inside such a period" in warning
    assert "one every 100.0 ms at the median (10 Hz)" in warning
    assert "MCAP records no per-message publisher" in warning and "--topic" in warning
    info = eps.metadata["interleaved"]
    assert info["stamps_back"] == N_SAFETY and info["extra_messages"] == N_SAFETY
    assert info["period_ms"] == pytest.approx(20.0) and info["extra_spacing_ms"] == pytest.approx(100.0)
    with pytest.raises(SourceError, match="records no per-message publisher"):
        open_source(tmp_path / "cmd_vel.mcap", publisher="/teleop")


def test_rosbag2_also_has_no_publisher(tmp_path: Path):
    path = write_rosbag2(tmp_path / "bag2", two_publishers())
    eps = open_source(path)
    assert any("rosbag2 records no per-message publisher" in w for w in eps.warnings)
    with pytest.raises(SourceError, match="rosbag2, which records no per-message publisher"):
        open_source(path, publisher="/teleop")


def test_ros1_bag_names_its_publishers_and_selects_one(tmp_path: Path):
    path = write_rosbag1(tmp_path / "cmd_vel.bag", two_publishers())
    eps = open_source(path)
    (warning,) = [w for w in eps.warnings if "publishers" in w]
    assert ("topic /cmd_vel has 2 publishers (callerid in the bag's connection headers): "
            f"/teleop {N_TELEOP} msgs at 50 Hz, /safety_node {N_SAFETY} msgs at 10 Hz") in warning
    assert "--publisher NAME" in warning
    assert not any("interleaved" in w for w in eps.warnings)  # named, not inferred
    assert [p["name"] for p in eps.metadata["publishers"]] == ["/teleop", "/safety_node"]
    assert eps.n_steps == N_TELEOP + N_SAFETY

    teleop = open_source(path, publisher="/teleop")
    assert teleop.n_steps == N_TELEOP and teleop.fps == 50.0 and teleop.warnings == []
    a = next(iter(teleop))
    np.testing.assert_allclose(a[:, 0], 0.5 + 0.001 * np.arange(N_TELEOP))
    safety = open_source(path, publisher="safety_node")  # the leading "/" is optional
    assert safety.n_steps == N_SAFETY and safety.fps == 10.0 and safety.metadata["publisher"] == "/safety_node"
    np.testing.assert_array_equal(next(iter(safety))[:, 0], 0.0)
    with pytest.raises(SourceError) as err:
        open_source(path, publisher="/joystick")
    text = str(err.value)
    assert "no publisher '/joystick'" in text and f"/teleop ({N_TELEOP} msgs)" in text and "\n" not in text


def test_cli_publisher_on_a_ros1_bag_and_refusal_on_mcap(run_cli, tmp_path: Path):
    bag = write_rosbag1(tmp_path / "cmd_vel.bag", two_publishers())
    code, out, err = run_cli("stats", bag, "--horizon", "10steps", "--json")
    assert code == 0 and "2 publishers" in err and "/safety_node 40 msgs at 10 Hz" in err
    code, out, err = run_cli("stats", bag, "--horizon", "10steps", "--publisher", "/teleop", "--json")
    assert code == 0, err
    doc = json.loads(out)
    res = doc["results"][0] if "results" in doc else doc
    assert res["source_info"]["publisher"] == "/teleop"
    assert res["source_info"]["publishers"] == [{"name": "/teleop", "n_messages": N_TELEOP, "rate_hz": 50.0}]
    mcap = write_mcap_ros2(tmp_path / "cmd_vel.mcap", two_publishers())
    code, out, err = run_cli("convert", mcap, "-o", tmp_path / "o.npz", "--publisher", "/teleop")
    assert code == 2 and err.count("fasttok: error") == 1 and "--publisher does not apply" in err


def test_one_jittery_publisher_is_not_called_interleaved():
    rng = np.random.default_rng(0)
    t = (np.arange(2000) * 20 * MS + rng.uniform(-4 * MS, 4 * MS, 2000)).astype(np.int64)
    t = np.delete(t, [100, 101, 500, 900])  # dropped messages
    assert interleave_evidence(t, t) is None
    assert interleave_evidence(t, None) is None


def test_resent_duplicates_dropped_and_counted(tmp_path: Path):
    msgs = [_twist(T0 + k * 20 * MS, T0 + k * 20 * MS, 0.01 * k, "/teleop") for k in range(50)]
    for k in (10, 30, 31):  # re-sent 3 ms later: same stamp, same payload
        msgs.append(_twist(T0 + k * 20 * MS + 3 * MS, T0 + k * 20 * MS, 0.01 * k, "/teleop"))
    msgs.append(_twist(T0 + 40 * 20 * MS + 3 * MS, T0 + 40 * 20 * MS, 9.0, "/teleop"))  # same stamp, other values
    for kind, write in (("mcap", lambda m: write_mcap_ros2(tmp_path / "d.mcap", m)),
                        ("rosbag1", lambda m: write_rosbag1(tmp_path / "d.bag", m))):
        eps = open_source(write(sorted_by_time(msgs)))
        assert eps.counts.duplicates_dropped == 3, kind
        assert any("dropped 3 re-sent duplicate message(s) (the same header stamp and values" in w
                   for w in eps.warnings), kind
        assert not any("interleaved" in w for w in eps.warnings), kind
        assert eps.rate.n_duplicates == 1  # the other payload at a repeated stamp: not a re-send
        a = next(iter(eps))
        np.testing.assert_allclose(a[:, 0], 0.01 * np.arange(50))


def test_resent_duplicates_function():
    v = np.array([[1.0, 2.0], [1.0, 2.0], [1.0, 3.0], [np.nan, 0.0], [np.nan, 0.0]])
    s = np.array([5, 5, 5, 7, 7], dtype=np.int64)
    np.testing.assert_array_equal(resent_duplicates(v, s), [1])
