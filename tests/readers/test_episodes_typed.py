"""``Episodes`` is immutable and carries typed source facts (issue 8, item 5)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from test_readers_by_name import _shuffled_log

from fasttok.episodes import Episodes, from_arrays
from fasttok.readers import open_source
from fasttok.sourceinfo import RateEstimate, ReadCounts, SourceStats, TopicChoice
from fasttok.testing.mcap_writer import write_mcap_ros2

FIXTURE = Path(__file__).parents[1] / "fixtures" / "metaworld-lerobot-v3"


def test_frozen_with_read_only_metadata():
    eps = from_arrays([np.zeros((5, 2))], fps=10.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        eps.fps = 20.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        eps.metadata["x"] = 1  # type: ignore[index]
    faster = eps.with_fps(20.0)
    assert (eps.fps, faster.fps) == (10.0, 20.0) and faster.fps_source == "--fps"


def test_count_does_not_mutate_and_reads_once():
    calls = []

    def factory():
        calls.append(1)
        return iter([np.zeros((3, 1)), np.ones((4, 1))])

    eps = Episodes(source="<gen>", fps=None, dim_names=["a0"], iter_factory=factory)
    before = dataclasses.replace(eps)
    assert eps.count() == 2 and eps.count() == 2
    assert eps.n_episodes is None and eps == before and repr(eps) == repr(before)  # a cache, not state
    assert len(calls) == 1
    train, val = eps.split(0.5)
    assert (train.n_episodes, val.n_episodes) == (1, 1)


def test_log_facts_are_typed_and_source_info_keeps_its_keys(tmp_path: Path):
    eps = open_source(write_mcap_ros2(tmp_path / "log.mcap", _shuffled_log(60)))
    assert isinstance(eps.rate, RateEstimate) and isinstance(eps.topic, TopicChoice)
    assert isinstance(eps.counts, ReadCounts) and eps.counts.duplicates_dropped == 0
    assert eps.topic.auto and eps.topic.ranking[0]["topic"] == eps.topic.topic
    info = eps.source_info()
    assert list(info) == ["format", "fps_source", "topic", "msgtype", "field", "timestamps", "splits_at_gaps",
                          "rate", "duplicates_dropped"]  # the order stats --json always had
    assert info["rate"] == eps.rate.to_dict() and info["splits_at_gaps"] == eps.rate.n_gaps
    assert "topic_ranking" not in eps.metadata and "rate" not in eps.metadata


def test_dataset_facts_are_typed():
    eps = open_source(FIXTURE)
    assert isinstance(eps.source_stats, SourceStats) and eps.source_stats.file == "meta/stats.json"
    assert eps.rate is None and eps.topic is None and eps.counts.nonfinite_values == 0
    assert len(eps.tasks) == len(eps.episode_ids) == eps.n_episodes
    assert list(eps.source_info()) == ["format", "fps_source", "codebase_version", "keys"]
    sub = eps.subset([3, 1], "pick")
    assert sub.episode_ids == (eps.episode_ids[1], eps.episode_ids[3]) and sub.tasks == (eps.tasks[1], eps.tasks[3])
    assert sub.episode_labels == sub.episode_ids


def test_one_nonfinite_warning_for_logs_and_arrays(tmp_path: Path):
    """Every reader words kept NaN/inf the same way, from fasttok.readers.finite (logs per message, arrays per episode)."""
    import math

    from test_readers_mcap import make_log

    from fasttok.testing.rosbag_writer import LogMessage

    msgs = make_log(n_eps=1, distractors=False)
    msgs[5] = LogMessage(msgs[5].topic, msgs[5].msgtype, msgs[5].log_ns, {**msgs[5].data, "gripper": math.nan})
    log = open_source(write_mcap_ros2(tmp_path / "nan.mcap", msgs))
    a = np.zeros((6, 2))
    a[2, 1] = np.inf
    np.savez(tmp_path / "nan.npz", first=a)
    arr = open_source(tmp_path / "nan.npz")
    tail = "; kept as-is, stats/train drop the chunks that contain them (--strict refuses them)"
    (log_w,) = [w for w in log.warnings if "NaN/inf" in w]
    (arr_w,) = arr.warnings
    assert log_w.endswith("1 NaN/inf value(s) in 1 message(s)" + tail)
    assert arr_w == "1 NaN/inf value(s) in 1 episode(s) (episode first: 1)" + tail
    assert log.counts.nonfinite_values == arr.counts.nonfinite_values == 1 and log.counts.nonfinite_messages == 1
