"""ROS1 .bag and rosbag2 (sqlite3, mcap storage) reader, through rosbags' real writers and AnyReader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_readers_mcap import T0, _header, expected_actions, make_log

from fasttok.errors import SourceError
from fasttok.readers import open_source
from fasttok.testing.rosbag_writer import LogMessage, write_rosbag1, write_rosbag2

WRITERS = {
    "rosbag1": lambda d, m: write_rosbag1(d / "log.bag", m),
    "sqlite3": lambda d, m: write_rosbag2(d / "bag2", m, storage="sqlite3"),
    "mcap": lambda d, m: write_rosbag2(d / "bag2", m, storage="mcap"),
}


@pytest.mark.parametrize("kind", list(WRITERS))
def test_reads_bags(tmp_path: Path, kind: str):
    path = WRITERS[kind](tmp_path, make_log())
    eps = open_source(path)
    assert eps.format == ("rosbag1" if kind == "rosbag1" else "rosbag2")
    if kind != "rosbag1":
        assert eps.metadata["storage"] == kind
    assert eps.fps == 80.0 and "header stamps" in eps.fps_source
    assert eps.n_episodes == 3
    for a, b in zip(eps, expected_actions()):
        np.testing.assert_array_equal(a, b)
    ranking = eps.topic.ranking
    assert ranking[0]["topic"] == "/robot/cmd"
    assert {r["topic"]: r["score"] for r in ranking}["/joint_states"] < ranking[0]["score"]
    js = open_source(path, topic="/joint_states")
    assert js.dim_names == ["j0", "j1"]


def test_rosbag2_metadata_yaml_path_and_field(tmp_path: Path):
    msgs = [LogMessage("/arm/command", "trajectory_msgs/msg/JointTrajectory", T0 + k * 10_000_000, {
        "header": _header(T0 + k * 10_000_000), "joint_names": ["a"],
        "points": [{"positions": [float(k)], "velocities": [float(-k)]}]}) for k in range(15)]
    path = write_rosbag2(tmp_path / "traj", msgs)
    eps = open_source(path / "metadata.yaml", field="points[0].velocities")
    np.testing.assert_array_equal(next(iter(eps))[:, 0], -np.arange(15.0))
    assert eps.fps == 100.0


def test_bad_bags(tmp_path: Path):
    bad = tmp_path / "bad.bag"
    bad.write_bytes(b"not a bag")
    with pytest.raises(SourceError, match="not a ROS1 bag"):
        open_source(bad)
    d = tmp_path / "broken"
    d.mkdir()
    (d / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 99}\n")
    with pytest.raises(SourceError) as err:
        open_source(d)
    assert "\n" not in str(err.value)


def test_no_candidate_in_bag(tmp_path: Path):
    msgs = [m for m in make_log(n_eps=1) if m.topic not in ("/robot/cmd",)]
    path = write_rosbag1(tmp_path / "state.bag", msgs)
    with pytest.raises(SourceError, match="no action topic.*/joint_states"):
        open_source(path)


def test_truncated_ros1_bag_is_one_clean_line(tmp_path: Path):
    path = write_rosbag1(tmp_path / "full.bag", make_log())
    data = path.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(SourceError) as err:
        open_source(cut)
    text = str(err.value)
    assert "\n" not in text and "('" not in text and ",)" not in text
    assert "damaged or truncated" in text and "reindex" in text
