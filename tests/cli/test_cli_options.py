"""Sources and options are validated before the first source is read; --help shows click-style metavars."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from conftest import LEROBOT_V3

from fasttok.testing.mcap_writer import write_mcap_json
from fasttok.testing.rosbag_writer import LogMessage
from fasttok_cli.app import COMMAND_MODULES


def _error(err: str) -> str:
    lines = [line for line in err.strip().splitlines() if line.startswith("fasttok:")]
    assert len(lines) == 1 and lines[0].startswith("fasttok: error: "), err
    return lines[0]


@pytest.fixture()
def mcap_log(tmp_path: Path) -> Path:
    msgs = [LogMessage("/cmd", "std_msgs/msg/Float64MultiArray", 1_700_000_000_000_000_000 + k * 20_000_000,
                       {"data": np.array([0.1 * k, -0.1 * k])}) for k in range(60)]
    return write_mcap_json(tmp_path / "log.mcap", msgs)


def test_a_missing_third_source_fails_before_the_first_is_read(episodes_npz, run_cli, tmp_path: Path):
    path, _ = episodes_npz
    missing = tmp_path / "gone.npz"
    code, out, err = run_cli("stats", path, LEROBOT_V3, missing)
    assert code == 2 and out == ""
    assert str(missing) in _error(err)
    assert "source:" not in err and "normalization" not in err  # nothing was read


def test_an_unrecognized_second_source_fails_at_once(episodes_npz, run_cli, tmp_path: Path):
    path, _ = episodes_npz
    odd = tmp_path / "notes.txt"
    odd.write_text("hello")
    code, _, err = run_cli("stats", path, odd)
    assert code == 2
    assert "not a recognized source" in _error(err) and "source:" not in err


@pytest.mark.parametrize(
    "name, content",
    [("empty.npy", b""), ("notes.npy", b"hello"), ("cut.npz", b"PK"), ("fake.mcap", b"not an mcap"),
     ("fake.parquet", b"xyz"), ("fake.bag", b"")],
)
def test_an_empty_or_foreign_third_file_fails_before_the_first_is_read(episodes_npz, run_cli, tmp_path: Path,
                                                                        name: str, content: bytes):
    path, _ = episodes_npz
    bad = tmp_path / name
    bad.write_bytes(content)
    code, out, err = run_cli("stats", path, LEROBOT_V3, bad)
    assert code == 2 and out == ""
    assert str(bad) in _error(err)
    assert "source:" not in err and "normalization" not in err  # nothing was read


def test_magic_check_accepts_real_files(tmp_path: Path):
    from fasttok_cli.source_options import check_sources

    np.save(tmp_path / "a.npy", np.zeros((3, 2)))
    np.savez(tmp_path / "b.npz")  # no members: an empty zip
    check_sources([tmp_path / "a.npy", tmp_path / "b.npz", LEROBOT_V3])


@pytest.mark.parametrize(
    "extra, flag",
    [(["--key", "data"], "--key"), (["--key", "action"], "--key")],
    ids=["key-data", "key-action-default-value-typed"],
)
def test_key_on_mcap_is_refused(mcap_log: Path, run_cli, extra: list[str], flag: str):
    code, _, err = run_cli("stats", mcap_log, "--horizon", "4steps", *extra)
    assert code == 2
    line = _error(err)
    assert flag in line and "mcap" in line and "source:" not in err


@pytest.mark.parametrize("extra", [["--topic", "/cmd"], ["--field", "data"], ["--gap-factor", "3"]])
def test_log_options_on_array_files_are_refused(episodes_npz, run_cli, extra: list[str]):
    path, _ = episodes_npz
    code, _, err = run_cli("stats", path, *extra)
    assert code == 2
    line = _error(err)
    assert extra[0] in line and "npz" in line


def test_key_on_npy_is_refused(tmp_path: Path, run_cli):
    npy = tmp_path / "one.npy"
    np.save(npy, np.zeros((20, 3)))
    code, _, err = run_cli("convert", npy, "-o", tmp_path / "out.npz", "--key", "action")
    assert code == 2 and "--key" in _error(err)
    assert not (tmp_path / "out.npz").exists()


def test_options_that_apply_still_work(mcap_log: Path, episodes_npz, run_cli):
    code, _, err = run_cli("stats", mcap_log, "--horizon", "4steps", "--topic", "/cmd", "--gap-factor", "4")
    assert code == 0, err
    path, _ = episodes_npz
    code, _, err = run_cli("stats", path, "--key", "action", "--dims", "0:3")
    assert code == 0, err


def test_mixed_sources_with_an_option_one_of_them_does_not_read(mcap_log: Path, episodes_npz, run_cli):
    path, _ = episodes_npz
    code, _, err = run_cli("stats", mcap_log, path, "--horizon", "4steps", "--topic", "/cmd")
    assert code == 2
    line = _error(err)
    assert str(path) in line and "one at a time" in line and "source:" not in err


# ---------------------------------------------------------------- --help


COMMANDS = [m.replace("_", "-") for m in COMMAND_MODULES]


def _help(run_cli, *args: str) -> str:
    code, out, err = run_cli(*args, "--help")
    assert code == 0, err
    return out


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help_shows_click_style_metavars(run_cli, command: str | None):
    out = _help(run_cli, *([command] if command else []))
    assert not re.search(r"<(bool|int|float|str|path|Path|list\[[A-Za-z]+\])>", out), out
    rows = [line for line in out.splitlines() if re.match(r"│ {1,2}\*? {0,4}--\w", line)]  # option rows, not wrapped help
    assert rows
    for line in rows:
        m = re.match(r"│\s*\*?\s*(--[\w,-]+)(?:\s+-\w)?\s+([A-Z.]+)\s", line)
        assert m, f"no metavar on: {line}"
    assert re.search(r"--help\s+-h\s+FLAG\s", out)
    assert not re.search(r"│ +--json", out) or re.search(r"--json\s+FLAG\s", out)


def test_help_metavars_per_type(run_cli):
    out = _help(run_cli, "stats")
    for flag, metavar in [("--strict", "FLAG"), ("--robot-units", "FLAG"), ("--stride", "INT"),
                          ("--fps", "FLOAT"), ("--horizon", "TEXT"), ("--plot", "PATH")]:
        assert re.search(rf"{flag}\s+(-\w\s+)?{metavar}\s", out), flag
    usage = next(line for line in out.splitlines() if "Usage:" in line)
    assert "SOURCES" in usage and "{sources}" not in usage
    assert re.search(r"--verbose\s+-v\s+FLAG\s", _help(run_cli))


@pytest.mark.parametrize(
    "args, word",
    [
        (["stats", "{src}", "--norm-stats", "{tmp}/nope.json"], "--norm-stats"),
        (["stats", "{src}", "--norm-stats", "tokenizer"], "norm_stats.json"),
        (["train", "{src}", "--horizon", "4xx", "-o", "{tmp}/tok"], "horizon '4xx'"),
        (["re-horizon", "fast-plus", "--horizon", "4xx", "--on", "{src}", "-o", "{tmp}/tok"], "horizon '4xx'"),
        (["build-dp", "--latency-profile", "{tmp}/nope.json", "--coverage", "{src}", "--horizon", "6steps",
          "-o", "{tmp}/dp"], "nope.json"),
    ],
    ids=["norm-stats-file", "norm-stats-tokenizer", "train-horizon", "re-horizon-horizon", "latency-profile"],
)
def test_bad_options_fail_before_the_source_is_read(tmp_path: Path, run_cli, args: list[str], word: str):
    src = tmp_path / "cut.npy"
    src.write_bytes(b"\x93NUMPY")  # reading it would fail: the option's error must come first
    code, _, err = run_cli(*[a.format(src=src, tmp=tmp_path) for a in args])
    assert code == 2
    line = _error(err)
    assert word in line and "cut.npy" not in line and "source:" not in err
