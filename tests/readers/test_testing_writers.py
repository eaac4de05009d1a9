"""fasttok.testing's log writers never replace a path, and leave nothing behind on failure."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fasttok.errors import ArtifactError
from fasttok.readers import open_source
from fasttok.testing.data import walk_chunks
from fasttok.testing.mcap_writer import write_mcap_json, write_mcap_protobuf, write_mcap_ros2
from fasttok.testing.rosbag_writer import LogMessage, write_rosbag1, write_rosbag2

WRITERS = {
    "mcap-ros2": (write_mcap_ros2, "log.mcap"),
    "mcap-json": (write_mcap_json, "log.mcap"),
    "mcap-protobuf": (write_mcap_protobuf, "log.mcap"),
    "rosbag1": (write_rosbag1, "log.bag"),
    "rosbag2": (write_rosbag2, "bag"),
}


def _messages(n: int = 12) -> list[LogMessage]:
    a = walk_chunks(np.random.default_rng(0), 1, n, 3)[0]
    return [LogMessage("/cmd", "std_msgs/msg/Float64MultiArray", 1_000_000_000 + i * 50_000_000, {"data": a[i]})
            for i in range(n)]


@pytest.mark.parametrize("kind", sorted(WRITERS))
def test_writes_once_and_never_replaces(tmp_path: Path, kind: str):
    write, name = WRITERS[kind]
    out = tmp_path / name
    assert write(out, _messages()) == out
    assert open_source(out).n_steps == 12
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(ArtifactError, match="never replace"):
        write(out, _messages(5))
    assert open_source(out).n_steps == 12  # the first log is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no temporary left


def test_foreign_file_is_kept(tmp_path: Path):
    foreign = tmp_path / "notes.bag"
    foreign.write_text("mine")
    with pytest.raises(ArtifactError):
        write_rosbag1(foreign, _messages())
    assert foreign.read_text() == "mine"


def test_rosbag2_into_an_empty_folder_and_failure_leaves_nothing(tmp_path: Path):
    (tmp_path / "bag").mkdir()
    write_rosbag2(tmp_path / "bag", _messages())
    assert open_source(tmp_path / "bag").n_steps == 12
    with pytest.raises(Exception, match="unknown"):  # rosbags' TypesysError
        write_mcap_ros2(tmp_path / "bad.mcap", [LogMessage("/x", "std_msgs/msg/NoSuchType", 1, {})])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]
