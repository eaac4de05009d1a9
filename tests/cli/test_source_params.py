"""The source options, declared once (fasttok_cli.source_params), taken by every command that reads a source."""

from __future__ import annotations

from pathlib import Path

import pytest

from fasttok.errors import InputError
from fasttok_cli.source_params import SOURCE_FLAGS, SourceOptions

ROOT = Path(__file__).resolve().parents[2]
PUSH = ROOT / "datasets" / "samples" / "mcap-ros2" / "push-v3.mcap"
SOURCE_COMMANDS = ("stats", "train", "re-horizon", "convert", "build-dp")


@pytest.mark.parametrize("command", SOURCE_COMMANDS)
def test_every_source_command_lists_every_source_option(run_cli, command):
    code, out, _err = run_cli(command, "--help")
    assert code == 0
    missing = [flag for flag in SOURCE_FLAGS.values() if flag not in out]
    assert not missing, f"{command} --help lacks {missing}"


def test_the_shared_set_is_the_issue_list():
    assert set(SOURCE_FLAGS.values()) == {"--key", "--dims", "--topic", "--field", "--fps", "--gap-factor", "--strict",
                                          "--joints", "--publisher", "--skip-bad-messages", "--skip-bad"}


def test_per_command_help_text(run_cli):
    _code, out, _err = run_cli("convert", "--help")
    assert "keeping and counting them" in out  # convert keeps NaN/inf rows unless --strict
    _code, out, _err = run_cli("build-dp", "--help")
    assert "the default period" in out


def test_build_dp_coverage_takes_the_log_options(run_cli, tmp_path, episodes_npz):
    npz, _ = episodes_npz
    # accepted by build-dp now, and refused for a format it does not apply to (one line, exit 2)
    code, _out, err = run_cli("build-dp", "--B", "40", "--steps", "6", "--coverage", npz, "--gap-factor", "3",
                              "-o", tmp_path / "dp")
    assert code == 2 and "--gap-factor does not apply to" in err and "(npz)" in err
    code, out, err = run_cli("build-dp", "--B", "60", "--steps", "4", "--coverage", PUSH, "--gap-factor", "3",
                             "--skip-bad-messages", "--json", "-o", tmp_path / "dp")
    assert code == 0, err
    assert '"coverage"' in out


def test_convert_takes_gap_factor(run_cli, tmp_path):
    code, _out, err = run_cli("convert", PUSH, "-o", tmp_path / "o.npz", "--gap-factor", "1000")
    assert code == 0, err
    assert "split the log" not in err  # no gap is 1000 × the median period
    code, _out, err = run_cli("convert", PUSH, "-o", tmp_path / "o2.npz")
    assert code == 0 and "split the log into 4 episode(s)" in err


def test_a_typed_default_counts_as_given(run_cli, tmp_path):
    code, _out, err = run_cli("stats", PUSH, "--key", "action")
    assert code == 2 and "--key does not apply to" in err


def test_source_options_check_values_and_the_keyword_form_still_works(episodes_npz):
    from fasttok_cli.source_options import check_sources, open_cli_source

    npz, eps = episodes_npz
    with pytest.raises(InputError, match="--gap-factor must be > 1"):
        SourceOptions(gap_factor=1.0).read_options()
    with pytest.raises(InputError, match="--joints 'a,a' must name distinct joints"):
        SourceOptions(joints="a,a").read_options()
    read = SourceOptions(key="action", dims="0:3,5", joints="a, b").read_options()
    assert read.dims == (0, 1, 2, 5) and read.joints == ("a", "b")
    with pytest.raises(InputError, match="--topic does not apply"):
        check_sources([npz], SourceOptions(topic="/x"))
    with pytest.raises(InputError, match="--topic does not apply"):
        check_sources([npz], topic="/x")  # the keyword form other commands use
    assert open_cli_source(npz, SourceOptions(dims="0:2"), announce=False).action_dim == 2
    assert open_cli_source(npz, dims="0:2", gap_factor=None, announce=False).action_dim == 2
