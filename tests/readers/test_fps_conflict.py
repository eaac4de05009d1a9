"""``--fps`` against a rate the source records: refused in one line naming both (never a silent override)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import LEROBOT_V3

from fasttok.errors import SourceError
from fasttok.readers import ReadOptions, open_source, open_subset
from fasttok.testing.data import sine_episodes
from fasttok.testing.mcap_writer import write_mcap_ros2
from fasttok.testing.rosbag_writer import LogMessage


def _npz(path, fps: float | None = 10.0):
    eps = sine_episodes(np.random.default_rng(0), 3, 2, lo=30, hi=40)
    extra = {} if fps is None else {"fps": np.array(fps)}
    np.savez(path, actions=np.concatenate(eps), episode_ends=np.cumsum([len(e) for e in eps]), **extra)
    return path


def _parquet(path, fps: float):
    table = pa.table({"action": pa.array([[0.1 * i, 0.2] for i in range(40)], pa.list_(pa.float64()))})
    pq.write_table(table.replace_schema_metadata({"fps": str(fps)}), path)
    return path


@pytest.mark.parametrize("kind", ["npz", "parquet", "lerobot"])
def test_a_conflicting_fps_is_refused_naming_both_rates(tmp_path, run_cli, kind):
    src = {"npz": lambda: _npz(tmp_path / "a.npz"), "parquet": lambda: _parquet(tmp_path / "a.parquet", 10.0),
           "lerobot": lambda: LEROBOT_V3}[kind]()
    own = open_source(src).fps
    assert own is not None
    with pytest.raises(SourceError, match=f"--fps {own * 2:g} Hz conflicts with the rate the source records, {own:g} Hz"):
        open_source(src, fps=own * 2)
    with pytest.raises(SourceError, match="conflicts"):
        open_subset(src, ReadOptions(fps=own * 2), [0])
    assert open_source(src, fps=own).fps == own  # the same rate is fine
    code, out, err = run_cli("stats", src, "--fps", f"{own * 2:g}", "--horizon", "4steps")
    lines = err.strip().splitlines()
    assert code == 2 and out == ""
    assert lines[-1].startswith("fasttok: error:") and f"{own:g} Hz" in lines[-1] and f"--fps {own * 2:g}" in lines[-1]
    assert "drop --fps" in lines[-1]


def test_fps_still_gives_a_rate_to_a_source_without_one(tmp_path):
    path = tmp_path / "ep.npy"
    np.save(path, np.zeros((20, 2)))
    assert open_source(path, fps=25).fps == 25.0
    assert open_source(_npz(tmp_path / "b.npz", fps=None), fps=25).fps == 25.0


def test_fps_overrides_a_log_estimate_and_says_so(tmp_path):
    t0 = 1_700_000_000_000_000_000
    msgs = [LogMessage("/action", "std_msgs/msg/Float64MultiArray", t0 + i * 100_000_000, {"data": [float(i), 1.0]})
            for i in range(30)]
    path = write_mcap_ros2(tmp_path / "a.mcap", msgs)
    assert open_source(path).fps == 10.0 and not any("--fps" in w for w in open_source(path).warnings)
    got = open_source(path, fps=20)
    assert got.fps == 20.0 and any("--fps 20 Hz overrides the 10 Hz its timestamps give" in w for w in got.warnings)
    assert not any("overrides" in w for w in open_source(path, fps=10).warnings)
