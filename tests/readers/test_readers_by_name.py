"""Logs read by joint name: reordering, refusal with the message index, --skip-bad-messages, stop/cancel trajectories.

Every log is written in tmp_path with the real mcap / rosbags writers and read back with the real libraries.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_readers_mcap import T0, _header

from fasttok.errors import SourceError
from fasttok.readers import open_source
from fasttok.testing.mcap_writer import write_mcap_json, write_mcap_protobuf, write_mcap_ros2
from fasttok.testing.rosbag_writer import LogMessage, write_rosbag1

STEP = 10_000_000  # 100 Hz
JOINTS = ["shoulder", "elbow", "wrist"]
WRITERS = {
    "mcap": lambda d, m: write_mcap_ros2(d / "log.mcap", m),
    "rosbag1": lambda d, m: write_rosbag1(d / "log.bag", m),
    "json": lambda d, m: write_mcap_json(d / "log.mcap", m),
    "protobuf": lambda d, m: write_mcap_protobuf(d / "log.mcap", m),
}


def _joint_state(k: int, names: list[str], values: dict[str, float] | None = None) -> LogMessage:
    t = T0 + k * STEP
    values = values or {n: 10.0 * i + k for i, n in enumerate(JOINTS)}
    return LogMessage("/arm/joint_command", "sensor_msgs/msg/JointState", t,
                      {"header": _header(t), "name": names, "position": [values[n] for n in names]})


def _shuffled_log(n: int = 40) -> list[LogMessage]:
    """JointState commands whose name order changes every third message."""
    orders = [JOINTS, ["wrist", "shoulder", "elbow"], ["elbow", "wrist", "shoulder"]]
    return [_joint_state(k, orders[k % 3]) for k in range(n)]


def _expected(n: int = 40, skip: tuple[int, ...] = ()) -> np.ndarray:
    ks = [k for k in range(n) if k not in skip]
    return np.array([[10.0 * i + k for i in range(3)] for k in ks])


@pytest.mark.parametrize("kind", list(WRITERS))
def test_joint_state_reordered_to_the_first_message(tmp_path: Path, kind: str):
    eps = open_source(WRITERS[kind](tmp_path, _shuffled_log()))
    assert eps.dim_names == JOINTS and eps.fps == 100.0
    np.testing.assert_array_equal(next(iter(eps)), _expected())
    assert eps.counts.skipped_messages is None and eps.warnings == []


@pytest.mark.parametrize("kind", list(WRITERS))
def test_other_names_or_length_refused_with_index_or_skipped_and_counted(tmp_path: Path, kind: str):
    msgs = _shuffled_log()
    msgs[7] = _joint_state(7, ["shoulder", "elbow", "gripper"], {"shoulder": 0.0, "elbow": 0.0, "gripper": 1.0})
    msgs[12] = _joint_state(12, ["shoulder", "elbow"])
    path = WRITERS[kind](tmp_path, msgs)
    with pytest.raises(SourceError) as err:
        open_source(path)
    text = str(err.value)
    assert "\n" not in text and "message 7 " in text and "gripper" in text and "--skip-bad-messages" in text

    eps = open_source(path, skip_bad_messages=True)
    np.testing.assert_array_equal(next(iter(eps)), _expected(skip=(7, 12)))
    skipped = eps.counts.skipped_messages
    assert skipped["count"] == 2 and skipped["by_kind"] == {"names": 2} and skipped["first_index"] == 7
    (warning,) = [w for w in eps.warnings if "dropped 2 of 40" in w]
    assert "message 7" in warning and "--skip-bad-messages" in warning


def test_values_of_another_length_than_the_names(tmp_path: Path):
    msgs = _shuffled_log(20)
    t = msgs[5].log_ns
    msgs[5] = LogMessage(msgs[5].topic, msgs[5].msgtype, t,
                         {"header": _header(t), "name": JOINTS, "position": [1.0, 2.0]})
    path = write_mcap_ros2(tmp_path / "len.mcap", msgs)
    with pytest.raises(SourceError, match=r"message 5 has 2 position value\(s\) for 3 joint names"):
        open_source(path)
    eps = open_source(path, skip_bad_messages=True)
    assert eps.counts.skipped_messages["by_kind"] == {"length": 1}
    assert eps.n_steps == 19


def _trajectory(k: int, names: list[str], empty: bool = False) -> LogMessage:
    t = T0 + k * STEP
    pos = {n: 10.0 * i + k for i, n in enumerate(JOINTS)}
    points = [] if empty else [{"positions": [pos[n] for n in names], "velocities": [0.0] * len(names)}]
    return LogMessage("/arm/trajectory_command", "trajectory_msgs/msg/JointTrajectory", t,
                      {"header": _header(t), "joint_names": names, "points": points})


@pytest.mark.parametrize("kind", list(WRITERS))
def test_trajectory_stop_messages_refused_with_index_or_skipped(tmp_path: Path, kind: str):
    # a cancel at start-up (message 0) and one mid-way; names in another order at message 3
    msgs = [_trajectory(k, ["elbow", "shoulder", "wrist"] if k == 3 else JOINTS, empty=k in (0, 9))
            for k in range(30)]
    path = WRITERS[kind](tmp_path, msgs)
    with pytest.raises(SourceError) as err:
        open_source(path)
    text = str(err.value)
    assert "message 0 is a JointTrajectory with no points (a stop/cancel message)" in text
    assert "--skip-bad-messages" in text

    eps = open_source(path, skip_bad_messages=True)
    assert eps.dim_names == JOINTS
    np.testing.assert_array_equal(next(iter(eps)), _expected(30, skip=(0, 9)))
    skipped = eps.counts.skipped_messages
    assert skipped == {"count": 2, "by_kind": {"no points": 2}, "first_index": 0,
                       "first": "is a JointTrajectory with no points (a stop/cancel message)"}
    vel = open_source(path, field="points[0].velocities", skip_bad_messages=True)
    assert vel.dim_names == JOINTS and vel.n_steps == 28
    with pytest.raises(SourceError, match="message 0 is a JointTrajectory with no points"):
        open_source(path, field="points[0].velocities")


def test_any_message_with_a_name_list_beside_its_array(tmp_path: Path):
    """A custom JSON message {names, values}: read by name like a JointState."""
    msgs = []
    for k in range(20):
        names = ["x", "y"] if k % 2 == 0 else ["y", "x"]
        vals = {"x": float(k), "y": -float(k)}
        msgs.append(LogMessage("/robot/cmd", "my_msgs/msg/NamedCommand", T0 + k * STEP,
                               {"names": names, "values": [vals[n] for n in names]}))
    msgs[11] = LogMessage("/robot/cmd", "my_msgs/msg/NamedCommand", T0 + 11 * STEP,
                          {"names": ["x", "z"], "values": [0.0, 0.0]})
    path = write_mcap_json(tmp_path / "named.mcap", msgs)
    with pytest.raises(SourceError, match="message 11 has joint names"):
        open_source(path)
    eps = open_source(path, skip_bad_messages=True)
    assert eps.dim_names == ["x", "y"]
    a = next(iter(eps))
    np.testing.assert_array_equal(a[:, 0], [k for k in range(20) if k != 11])
    np.testing.assert_array_equal(a[:, 1], -a[:, 0])


def test_cli_refuses_with_index_and_reports_the_skip_count(run_cli, tmp_path: Path):
    msgs = _shuffled_log(60)
    msgs[20] = _joint_state(20, ["shoulder", "elbow"])
    path = write_mcap_ros2(tmp_path / "bad.mcap", msgs)
    code, out, err = run_cli("stats", path, "--horizon", "10steps")
    lines = [ln for ln in err.splitlines() if ln.startswith("fasttok: error")]
    assert code == 2 and len(lines) == 1 and "message 20" in lines[0] and "Traceback" not in err

    code, out, err = run_cli("stats", path, "--horizon", "10steps", "--skip-bad-messages", "--json")
    assert code == 0, err
    assert "dropped 1 of 60 message(s)" in err
    doc = json.loads(out)
    res = doc["results"][0] if "results" in doc else doc
    assert res["source_info"]["skipped_messages"]["count"] == 1
    assert res["source_info"]["skipped_messages"]["first_index"] == 20


@pytest.mark.parametrize("kind", ["mcap", "rosbag1"])
def test_joints_option_fixes_order_and_selects(tmp_path: Path, kind: str):
    msgs = _shuffled_log(30)
    msgs[4] = _joint_state(4, ["shoulder", "elbow"])  # lacks the wrist
    path = WRITERS[kind](tmp_path, msgs)
    eps = open_source(path, joints=("wrist", "shoulder"), skip_bad_messages=True)
    assert eps.dim_names == ["wrist", "shoulder"]
    want = _expected(30, skip=(4,))[:, [2, 0]]
    np.testing.assert_array_equal(next(iter(eps)), want)
    assert eps.counts.skipped_messages["by_kind"] == {"names": 1}
    with pytest.raises(SourceError, match=r"message 4 has joint names \['shoulder', 'elbow'\], without \['wrist'\]"):
        open_source(path, joints=("wrist", "shoulder"))
    # the elbow-only order works without the wrist, so message 4 is fine then
    assert open_source(path, joints=("elbow",)).n_steps == 30
    with pytest.raises(SourceError, match="message 0 has joint names .* without \\['hand'\\]"):
        open_source(path, joints=("hand",))


def test_cli_joints(run_cli, tmp_path: Path):
    path = write_mcap_ros2(tmp_path / "js.mcap", _shuffled_log(30))
    out = tmp_path / "o.npz"
    code, _out, err = run_cli("convert", path, "-o", out, "--joints", "elbow,shoulder")
    assert code == 0, err
    with np.load(out) as z:
        assert list(z["dim_names"]) == ["elbow", "shoulder"]
        np.testing.assert_array_equal(z["actions"][:, 0] - z["actions"][:, 1], 10.0)
    code, _out, err = run_cli("convert", path, "-o", tmp_path / "p.npz", "--joints", "elbow,elbow")
    assert code == 2 and "distinct joints" in err


def test_log_options_refused_on_array_files(run_cli, tmp_path: Path, episodes_npz):
    path, _eps = episodes_npz
    for flags in (["--skip-bad-messages"], ["--joints", "a,b"], ["--publisher", "/teleop"]):
        code, _out, err = run_cli("convert", path, "-o", tmp_path / "o.npz", *flags)
        assert code == 2 and f"{flags[0]} does not apply" in err, (flags, err)
