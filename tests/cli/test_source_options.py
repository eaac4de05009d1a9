"""How the CLI reports a source on stderr: summary, topic ranking, gap splits, rate facts; convert's OUT checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
PUSH = ROOT / "datasets" / "samples" / "mcap-ros2" / "push-v3.mcap"
FIXTURE = Path(__file__).parents[1] / "fixtures" / "metaworld-lerobot-v3"


def _convert(run_cli, tmp_path, *flags, pre=()):
    return run_cli(*pre, "convert", PUSH, "-o", tmp_path / "o.npz", *flags)


def test_auto_detected_topic_shows_ranking_and_gap_splits(run_cli, tmp_path):
    code, _out, err = _convert(run_cli, tmp_path)
    assert code == 0
    assert "topic ranking" in err and "topic=/robot/state" in err
    assert "split the log into 4 episode(s) at 3 time gap(s) longer than 5 × 12.5" in err
    assert "count/span" not in err  # rate facts wait for -v


def test_quiet_hides_ranking_and_splits(run_cli, tmp_path):
    code, _out, err = _convert(run_cli, tmp_path, pre=("-q",))
    assert code == 0
    assert "topic ranking" not in err and "topic=" not in err and "split the log" not in err


def test_given_topic_ranking_only_at_verbose(run_cli, tmp_path):
    code, _out, err = _convert(run_cli, tmp_path, "--topic", "/robot/cmd")
    assert code == 0
    assert "topic ranking" not in err and "dims=None" not in err
    code, _out, err = _convert(run_cli, tmp_path, "--topic", "/robot/cmd", pre=("-v",))
    assert code == 0
    assert "topic ranking" in err and "--topic" in err and "dims=None" not in err


def test_verbose_shows_rate_facts(run_cli, tmp_path):
    code, _out, err = _convert(run_cli, tmp_path, pre=("-v",))
    assert code == 0
    line = next(ln for ln in err.splitlines() if ln.startswith("rate ("))
    assert "median period" in line and "count/span" in line and "snapped to the standard rate 80 Hz" in line


def test_no_split_line_without_gaps(run_cli, tmp_path):
    code, _out, err = run_cli("convert", FIXTURE, "-o", tmp_path / "o.npz")
    assert code == 0 and "split the log" not in err and "topic ranking" not in err


@pytest.mark.parametrize("name", ["out.parquet", "out.txt"])
def test_convert_refuses_file_suffix_for_lerobot(run_cli, tmp_path, name):
    out = tmp_path / name
    code, _out, err = run_cli("convert", FIXTURE, "-o", out)
    assert code == 2
    (line,) = err.strip().splitlines()
    assert line.startswith("fasttok: error:") and name in line and "--format lerobot" in line
    assert not out.exists()


def test_convert_explicit_lerobot_and_dotted_directory_names(run_cli, tmp_path):
    code, _out, _err = run_cli("convert", FIXTURE, "-o", tmp_path / "out.parquet", "--format", "lerobot")
    assert code == 0 and (tmp_path / "out.parquet" / "meta" / "info.json").is_file()
    code, _out, _err = run_cli("convert", FIXTURE, "-o", tmp_path / "mw-v3.0")
    assert code == 0 and (tmp_path / "mw-v3.0" / "meta" / "info.json").is_file()


def test_infer_format():
    from fasttok.errors import InputError
    from fasttok.writers import infer_format

    assert infer_format("a/b.NPZ") == "npz" and infer_format("a/ds") == "lerobot"
    assert infer_format("a/pusht-v1.2") == "lerobot"
    with pytest.raises(InputError):
        infer_format("a/b.parquet")
    np.testing.assert_equal(infer_format(Path("x.npz")), "npz")
