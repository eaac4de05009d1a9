"""MCAP reader: ROS2 (ros2msg, ros2idl), JSON and protobuf encodings, topic ranking, overrides, bad inputs.

Every file is written in tmp_path through fasttok's own writers and read with the real libraries.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fasttok.errors import SourceError
from fasttok.readers import open_source
from fasttok.testing.mcap_writer import write_mcap_json, write_mcap_protobuf, write_mcap_ros2
from fasttok.testing.rosbag_writer import LogMessage, sorted_by_time

STEP_NS = 12_500_000  # 80 Hz
T0 = 1_700_000_000_000_000_000


def _header(ns: int) -> dict:
    return {"stamp": {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}, "frame_id": "base"}


def expected_actions(n_eps: int = 3, steps: int = 40) -> list[np.ndarray]:
    rng = np.random.default_rng(1)
    return [rng.uniform(-1, 1, size=(steps + 5 * e, 4)) for e in range(n_eps)]


def make_log(n_eps: int = 3, steps: int = 40, gap_s: float = 2.0, distractors: bool = True) -> list[LogMessage]:
    """A robot log: /robot/cmd (EefDelta, 80 Hz) + /joint_states, /robot/state, /rosout; gaps between episodes."""
    rng = np.random.default_rng(2)
    msgs = []
    t0 = T0
    for e, acts in enumerate(expected_actions(n_eps, steps)):
        for k, a in enumerate(acts):
            stamp = t0 + k * STEP_NS + int(rng.uniform(-1e5, 1e5))
            log = stamp + 1_000_000
            msgs.append(LogMessage("/robot/cmd", "fasttok_msgs/msg/EefDelta", log,
                                   {"header": _header(stamp), "delta": a[:3], "gripper": float(a[3])}))
            if distractors:
                msgs.append(LogMessage("/joint_states", "sensor_msgs/msg/JointState", log + 100,
                                       {"header": _header(stamp), "name": ["j0", "j1"], "position": [k, -k]}))
                if k % 2 == 0:
                    msgs.append(LogMessage("/robot/state", "std_msgs/msg/Float64MultiArray", log + 200,
                                           {"data": np.full(6, float(k))}))
                if k % 40 == 0:
                    msgs.append(LogMessage("/rosout", "std_msgs/msg/String", log + 300, {"data": f"ep {e}"}))
        t0 += len(acts) * STEP_NS + int(gap_s * 1e9)
    return sorted_by_time(msgs)


WRITERS = {
    "ros2msg": lambda p, m: write_mcap_ros2(p, m, schema_encoding="ros2msg"),
    "ros2idl": lambda p, m: write_mcap_ros2(p, m, schema_encoding="ros2idl"),
    "json": write_mcap_json,
    "protobuf": write_mcap_protobuf,
}


@pytest.mark.parametrize("encoding", list(WRITERS))
def test_reads_every_encoding(tmp_path: Path, encoding: str):
    path = WRITERS[encoding](tmp_path / "log.mcap", make_log())
    eps = open_source(path)
    assert eps.format == "mcap"
    assert eps.fps == 80.0 and "header stamps" in eps.fps_source
    assert eps.dim_names == ["delta[0]", "delta[1]", "delta[2]", "gripper"]
    assert eps.n_episodes == 3 and eps.rate.n_gaps == 2
    got = list(eps)
    for a, b in zip(got, expected_actions()):
        np.testing.assert_array_equal(a, b)
    ranking = eps.topic.ranking
    assert ranking[0]["topic"] == "/robot/cmd" and ranking[0]["dims"] == 4
    by_topic = {r["topic"]: r for r in ranking}
    assert by_topic["/joint_states"]["score"] < ranking[0]["score"]
    assert by_topic["/rosout"]["score"] is None
    assert set(ranking[0]) == {"topic", "type", "score", "n_messages", "dims", "reason"}
    assert eps.warnings == []
    # re-iterable
    assert sum(len(a) for a in eps) == eps.n_steps


def test_topic_override_and_joint_state_keyed_by_name(tmp_path: Path):
    msgs = []
    for k in range(30):
        t = T0 + k * 10_000_000
        names, pos = (["a", "b", "c"], [k, 10 + k, 20 + k]) if k % 2 == 0 else (["c", "a", "b"], [20 + k, k, 10 + k])
        msgs.append(LogMessage("/joint_command", "sensor_msgs/msg/JointState", t,
                               {"header": _header(t), "name": names, "position": pos}))
        msgs.append(LogMessage("/joint_states", "sensor_msgs/msg/JointState", t + 5,
                               {"header": _header(t), "name": ["a"], "velocity": [float(k)]}))
    path = write_mcap_ros2(tmp_path / "js.mcap", sorted_by_time(msgs))
    eps = open_source(path)
    assert eps.topic.topic == "/joint_command"
    assert eps.dim_names == ["a", "b", "c"] and eps.fps == 100.0
    a = next(iter(eps))
    np.testing.assert_array_equal(a[:, 1] - a[:, 0], 10.0)
    np.testing.assert_array_equal(a[:, 2] - a[:, 0], 20.0)
    js = open_source(path, topic="/joint_states")
    assert js.dim_names == ["a"]
    np.testing.assert_array_equal(next(iter(js))[:, 0], np.arange(30.0))


def test_field_override_joint_trajectory(tmp_path: Path):
    msgs = []
    for k in range(20):
        t = T0 + k * 20_000_000
        msgs.append(LogMessage("/arm/trajectory", "trajectory_msgs/msg/JointTrajectory", t, {
            "header": _header(t), "joint_names": ["s", "e"],
            "points": [{"positions": [k, k + 1.0], "velocities": [-k, -k - 1.0],
                        "time_from_start": {"sec": 0, "nanosec": 100}}]}))
    path = write_mcap_ros2(tmp_path / "traj.mcap", msgs)
    eps = open_source(path)
    assert eps.dim_names == ["s", "e"] and eps.fps == 50.0
    np.testing.assert_array_equal(next(iter(eps))[:, 0], np.arange(20.0))
    vel = open_source(path, field="points[0].velocities")
    np.testing.assert_array_equal(next(iter(vel))[:, 0], -np.arange(20.0))
    with pytest.raises(SourceError, match="no field 'nope'"):
        open_source(path, field="points[0].nope")


def test_twist_jointjog_multiarray(tmp_path: Path):
    msgs = []
    for k in range(20):
        t = T0 + k * 10_000_000
        msgs.append(LogMessage("/cmd_vel", "geometry_msgs/msg/Twist", t,
                               {"linear": {"x": k, "y": 1, "z": 2}, "angular": {"x": 3, "y": 4, "z": 5}}))
        msgs.append(LogMessage("/servo/jog", "control_msgs/msg/JointJog", t + 1,
                               {"header": _header(t), "joint_names": ["j"], "displacements": [k * 0.5]}))
        msgs.append(LogMessage("/policy/action", "std_msgs/msg/Float32MultiArray", t + 2,
                               {"data": np.array([k, k, k], dtype=np.float32)}))
    path = write_mcap_json(tmp_path / "mixed.mcap", sorted_by_time(msgs))
    tw = open_source(path, topic="/cmd_vel")
    assert tw.action_dim == 6 and tw.dim_names[0] == "linear.x"
    np.testing.assert_array_equal(next(iter(tw))[3], [3, 1, 2, 3, 4, 5])
    path2 = write_mcap_ros2(tmp_path / "mixed2.mcap", sorted_by_time(msgs))
    jog = open_source(path2, topic="/servo/jog")
    assert jog.dim_names == ["j"]
    np.testing.assert_array_equal(next(iter(jog))[:, 0], np.arange(20) * 0.5)
    arr = open_source(path2, topic="/policy/action")
    assert arr.action_dim == 3
    tw2 = open_source(path2, topic="/cmd_vel")
    np.testing.assert_array_equal(next(iter(tw2))[3], [3, 1, 2, 3, 4, 5])


def _one_line(err: pytest.ExceptionInfo) -> str:
    text = str(err.value)
    assert "\n" not in text and text
    return text


def test_missing_file_and_not_an_mcap(tmp_path: Path):
    with pytest.raises(SourceError) as err:
        open_source(tmp_path / "nope.mcap")
    assert "not found" in _one_line(err)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(SourceError) as err:
        open_source(bad)
    assert "not an MCAP" in _one_line(err)


def test_truncated_mcap_recovers_complete_chunks(tmp_path: Path):
    path = tmp_path / "full.mcap"
    write_mcap_ros2(path, make_log(distractors=False), chunk_size=2048)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    eps = open_source(cut)
    n = eps.n_steps
    assert 0 < n < 135
    assert any("truncated" in w and "recovered" in w for w in eps.warnings)
    assert eps.metadata["truncated"]["recovered_on_topic"] == n
    got = np.concatenate(list(eps))
    np.testing.assert_array_equal(got, np.concatenate(expected_actions())[:n])


def test_no_candidate_lists_topics(tmp_path: Path):
    msgs = [m for m in make_log(n_eps=1) if m.topic != "/robot/cmd"]
    path = write_mcap_ros2(tmp_path / "state_only.mcap", msgs)
    with pytest.raises(SourceError) as err:
        open_source(path)
    text = _one_line(err)
    assert "no action topic" in text and "/joint_states" in text and "/rosout" in text and "--topic" in text
    with pytest.raises(SourceError, match="not in"):
        open_source(path, topic="/missing")


def test_ambiguous_topics(tmp_path: Path):
    msgs = []
    for k in range(10):
        for topic in ("/left_arm", "/right_arm"):
            msgs.append(LogMessage(topic, "std_msgs/msg/Float64MultiArray", T0 + k * 10_000_000, {"data": [k, k]}))
    path = write_mcap_ros2(tmp_path / "two.mcap", msgs)
    with pytest.raises(SourceError) as err:
        open_source(path)
    text = _one_line(err)
    assert "ambiguous" in text and "/left_arm" in text and "/right_arm" in text and "--topic" in text
    assert open_source(path, topic="/right_arm").action_dim == 2


def test_nan_actions_strict_and_not(tmp_path: Path):
    msgs = make_log(n_eps=1, distractors=False)
    bad = msgs[5]
    msgs[5] = LogMessage(bad.topic, bad.msgtype, bad.log_ns, {**bad.data, "gripper": math.nan})
    for writer in (write_mcap_ros2, write_mcap_json):
        path = writer(tmp_path / f"nan_{writer.__name__}.mcap", msgs)
        eps = open_source(path)
        assert eps.counts.nonfinite_values == 1
        assert any("NaN" in w for w in eps.warnings)
        assert np.isnan(next(iter(eps))[5, 3])
        with pytest.raises(SourceError) as err:
            open_source(path, strict=True)
        assert "NaN" in _one_line(err)


def test_nonmonotonic_and_duplicate_timestamps(tmp_path: Path):
    order = [0, 1, 2, 4, 3, 5, 6, 7, 8, 9, 10, 11]
    msgs = [LogMessage("/action", "std_msgs/msg/Float64MultiArray", T0 + i * 20_000_000, {"data": [float(i)]})
            for i in order]
    msgs.append(LogMessage("/action", "std_msgs/msg/Float64MultiArray", T0 + 11 * 20_000_000, {"data": [11.0]}))
    path = write_mcap_json(tmp_path / "order.mcap", msgs)  # file order, not time order
    eps = open_source(path)
    assert eps.fps == 50.0 and "log time" in eps.fps_source
    np.testing.assert_array_equal(next(iter(eps))[:, 0], np.arange(12.0))
    rate = eps.rate.to_dict()
    assert rate["n_nonmonotonic"] == 1 and rate["n_duplicates"] == 0
    assert eps.counts.duplicates_dropped == 1  # same log time, same values: a re-send
    assert any("non-monotonic" in w for w in eps.warnings)
    assert any("duplicate" in w for w in eps.warnings)


def test_varying_dimension(tmp_path: Path):
    msgs = [LogMessage("/action", "std_msgs/msg/Float64MultiArray", T0 + k * 10_000_000,
                       {"data": [1.0] * (3 if k < 5 else 4)}) for k in range(10)]
    for writer in (write_mcap_ros2, write_mcap_protobuf):
        path = writer(tmp_path / f"vary_{writer.__name__}.mcap", msgs)
        with pytest.raises(SourceError) as err:
            open_source(path)
        text = _one_line(err)
        assert "varying action dimension" in text and "message 5" in text


def test_committed_samples_read_alike():
    root = Path(__file__).resolve().parents[2] / "datasets" / "samples"
    ref = np.load(root / "npz" / "reach-v3.npz")
    for rel in ("mcap-ros2/reach-v3.mcap", "mcap-json/reach-v3.mcap", "mcap-protobuf/reach-v3.mcap",
                "rosbag2/reach-v3", "rosbag1/reach-v3.bag"):
        eps = open_source(root / rel)
        assert eps.fps == 80.0, rel
        assert eps.n_episodes == len(ref["episode_ends"]) == 4, rel
        assert eps.topic.topic == "/robot/cmd"
        np.testing.assert_array_equal(np.concatenate(list(eps)), ref["actions"])


def test_shrinking_array_is_not_broadcast(tmp_path: Path):
    msgs = [LogMessage("/action", "std_msgs/msg/Float64MultiArray", T0 + k * 10_000_000,
                       {"data": [1.0] * (3 if k != 4 else 1)}) for k in range(10)]
    msgs += [LogMessage("/cmd", "fasttok_msgs/msg/EefDelta", T0 + k * 10_000_000, {"delta": [1.0, 2.0, 3.0]})
             for k in range(10)]
    path = write_mcap_json(tmp_path / "shrink.mcap", msgs)
    with pytest.raises(SourceError, match="message 4 has 1 values"):
        open_source(path, topic="/action")
    bad = [LogMessage("/cmd", "fasttok_msgs/msg/EefDelta", T0 + k * 10_000_000,
                      {"delta": [1.0, 2.0, 3.0] if k != 2 else [1.0], "gripper": 0.0}) for k in range(10)]
    with pytest.raises(SourceError, match="message 2 has 2 values"):
        open_source(write_mcap_json(tmp_path / "shrink2.mcap", bad))


SAMPLE = Path(__file__).resolve().parents[2] / "datasets" / "samples" / "mcap-ros2" / "pick-place-v3.mcap"


def test_cut_inside_the_only_chunk_says_so(tmp_path: Path):
    data = SAMPLE.read_bytes()
    cut = tmp_path / "half.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(SourceError) as err:
        open_source(cut)
    text = _one_line(err)
    assert "truncated inside a chunk" in text and "no complete message could be recovered" in text
    assert f"of {len(data) // 2} bytes readable" in text and "0 complete chunk(s)" in text
    assert "no readable channels" not in text


def test_cut_multi_chunk_file_keeps_complete_chunks_with_a_warning(tmp_path: Path):
    path = tmp_path / "full.mcap"
    write_mcap_ros2(path, make_log(), chunk_size=1024)
    total = open_source(path).n_steps
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    eps = open_source(cut)
    assert 0 < eps.n_steps < total
    assert any("truncated" in w and "complete chunk(s)" in w for w in eps.warnings), eps.warnings
    assert eps.metadata["truncated"]["complete_chunks"] > 1
    assert eps.metadata["truncated"]["readable_bytes"] < len(data) // 2


def test_empty_log_holds_no_steps(tmp_path: Path):
    path = write_mcap_ros2(tmp_path / "empty.mcap", [])
    with pytest.raises(SourceError) as err:
        open_source(path)
    assert "holds no steps (empty dataset" in _one_line(err)


def test_nan_warning_says_chunks_are_dropped(tmp_path: Path):
    msgs = make_log(n_eps=1, distractors=False)
    bad = msgs[5]
    msgs[5] = LogMessage(bad.topic, bad.msgtype, bad.log_ns, {**bad.data, "gripper": math.nan})
    eps = open_source(write_mcap_json(tmp_path / "nan.mcap", msgs))
    (warning,) = [w for w in eps.warnings if "NaN" in w]
    assert "chunks" in warning and "stats/train" in warning and "--strict" in warning


def test_log_readers_share_the_topic_choice():
    from fasttok.readers import mcap_reader, messages, rosbag

    assert mcap_reader.choose_topic is messages.choose_topic
    assert rosbag.choose_topic is messages.choose_topic
    for mod in (mcap_reader, rosbag):  # no private copies of the probing left behind
        assert not hasattr(mod, "rank_topics") and not hasattr(mod, "select_topic")


def test_choose_topic_probes_candidates_only():
    from fasttok.readers import ReadOptions
    from fasttok.readers.messages import choose_topic

    probed: list[str] = []

    def first(topic: str):
        probed.append(topic)
        if topic == "/broken/cmd":
            raise ValueError("bad bytes")
        return {"data": [1.0, 2.0]} if topic == "/arm/cmd" else {"data": [0.0]}

    topics = [("/arm/cmd", "std_msgs/msg/Float64MultiArray", 10), ("/rosout", "rcl_interfaces/msg/Log", 3),
              ("/broken/cmd", "std_msgs/msg/Float64MultiArray", 10), ("/arm/state", "std_msgs/msg/Float64MultiArray", 0)]
    choice = choose_topic(topics, first, ReadOptions(), "log")
    assert choice.topic == "/arm/cmd" and choice.extractor.dims == 2
    assert sorted(probed) == ["/arm/cmd", "/broken/cmd"]  # excluded and empty topics are not decoded
    notes = {r["topic"]: r["reason"] for r in choice.ranking}
    assert "cannot decode (ValueError)" in notes["/broken/cmd"]
    with pytest.raises(SourceError, match="cannot decode topic /broken/cmd"):
        choose_topic(topics, first, ReadOptions(topic="/broken/cmd"), "log")
    with pytest.raises(SourceError, match="holds no steps"):
        choose_topic([("/a", "std_msgs/msg/Float64MultiArray", 0)], first, ReadOptions(), "log")


def test_out_of_order_topic_is_reordered_into_a_spool_when_spilled(tmp_path: Path, monkeypatch):
    """Sorting a spilled (memory-mapped) topic gathers it block by block into a new spool, not into RAM."""
    rng = np.random.default_rng(5)
    n = 400
    order = np.arange(n)
    for i in range(0, n - 1, 7):  # local swaps: non-monotonic file order
        order[i], order[i + 1] = order[i + 1], order[i]
    msgs = [LogMessage("/action", "std_msgs/msg/Float64MultiArray", T0 + int(i) * 20_000_000,
                       {"data": [float(i), float(rng.normal())]}) for i in order]
    for i in (10, 200, 201):  # duplicated stamps
        msgs.append(LogMessage("/action", "std_msgs/msg/Float64MultiArray", T0 + i * 20_000_000,
                               {"data": [float(i), 0.0]}))
    path = write_mcap_json(tmp_path / "unordered.mcap", msgs)
    ref_eps = open_source(path)
    ref = [e.copy() for e in ref_eps]
    assert ref_eps.rate.n_nonmonotonic > 0 and ref_eps.rate.n_duplicates == 3
    assert not any(isinstance(e, np.memmap) for e in ref)

    monkeypatch.setattr("fasttok.readers.spool.DEFAULT_SPILL_BYTES", 256)
    got = list(open_source(path))
    assert len(got) == len(ref)
    for a, b in zip(ref, got):
        assert isinstance(b, np.memmap) or isinstance(b.base, np.memmap)
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.concatenate(got)[:, 0], np.arange(n, dtype=float))


def test_a_complete_mcap_is_read_through_its_summary_and_read_once(tmp_path: Path):
    """A file with a summary: counts come from it (no linear pre-scan), messages through the index, one pass."""
    from fasttok.readers.mcap_reader import _scan

    path = write_mcap_ros2(tmp_path / "a.mcap", make_log())
    scan = _scan(path)
    assert not scan.truncated and not scan.first  # the summary answered: no record was parsed to count
    assert sum(scan.counts.values()) == len(make_log())
    eps = open_source(path)
    for got, want in zip(eps, expected_actions()):
        np.testing.assert_allclose(got, want)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-200])  # the footer gone: the linear scan still recovers the log
    assert _scan(cut).truncated
