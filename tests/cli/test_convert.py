"""``fasttok convert`` end to end through the CLI entry point."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fasttok.readers import open_source
from fasttok_cli.app import main

FIXTURE = Path(__file__).parents[1] / "fixtures" / "metaworld-lerobot-v3"


def _error_line(capfd) -> str:
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) >= 1
    return err[-1]


def test_convert_fixture_to_lerobot_reads_back(tmp_path, capfd):
    out = tmp_path / "mw"
    assert main(["convert", str(FIXTURE), "-o", str(out)]) == 0
    captured = capfd.readouterr()
    assert "wrote" in captured.out and "30 episode(s)" in captured.out
    assert "lerobot-v3.0" in captured.err  # the source summary goes to stderr
    src, back = open_source(FIXTURE), open_source(out)
    assert back.n_episodes == 30 and back.fps == 80.0
    for a, b in zip(src, back, strict=True):
        np.testing.assert_array_equal(a, b)


def test_convert_to_npz_json_with_dims(tmp_path, capfd):
    out = tmp_path / "mw.npz"
    assert main(["convert", str(FIXTURE), "-o", str(out), "--dims", "0:3", "--json"]) == 0
    doc = json.loads(capfd.readouterr().out)
    assert doc["result"]["format"] == "npz" and doc["result"]["action_dim"] == 3
    assert doc["format"] == 1 and doc["output"] == str(out)
    assert doc["source"]["n_episodes"] == 30
    with np.load(out) as z:
        assert z["actions"].shape == (1663, 3)
        assert z["episode_ends"][-1] == 1663 and float(z["fps"]) == 80.0
        assert list(z["dim_names"]) == ["dx", "dy", "dz"]


def test_convert_format_flag_overrides_suffix(tmp_path, capfd):
    out = tmp_path / "plain"
    assert main(["convert", str(FIXTURE), "-o", str(out), "--format", "npz", "--key", "action,observation.state"]) == 0
    assert out.is_file()  # an .npz archive, although OUT has no suffix
    with np.load(out) as z:
        assert z["actions"].shape == (1663, 43)


def test_npy_to_lerobot_needs_fps(tmp_path, capfd):
    np.save(tmp_path / "ep.npy", np.zeros((5, 2)))
    out = tmp_path / "ds"
    assert main(["convert", str(tmp_path / "ep.npy"), "-o", str(out)]) == 2
    line = _error_line(capfd)
    assert line.startswith("fasttok: error:") and "--fps" in line
    assert not out.exists()  # nothing half-written
    assert main(["convert", str(tmp_path / "ep.npy"), "-o", str(out), "--fps", "10"]) == 0
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["fps"] == 10.0 and info["total_frames"] == 5


@pytest.mark.parametrize(
    "make_args, expect",
    [
        (lambda tmp: [str(tmp / "nope"), "-o", str(tmp / "o")], "source not found"),
        (lambda tmp: [str(FIXTURE), "-o", str(tmp / "o"), "--key", "effort"], "observation.state"),
        (lambda tmp: [_empty_dataset(tmp), "-o", str(tmp / "o")], "no episodes"),
        (lambda tmp: [str(FIXTURE), "-o", str(tmp / "o"), "--dims", "0:9"], "--dims"),
        (lambda tmp: [str(FIXTURE), "-o", str(tmp / "o"), "--format", "hdf5"], "--format"),
    ],
)
def test_errors_exit_2_with_one_line(tmp_path, capfd, make_args, expect):
    assert main(["convert", *make_args(tmp_path)]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("fasttok: error:") and expect in err[0]
    assert not (tmp_path / "o").exists()


def _empty_dataset(tmp: Path) -> str:
    root = tmp / "empty"
    (root / "meta").mkdir(parents=True)
    info = json.loads((FIXTURE / "meta" / "info.json").read_text())
    info.update(total_episodes=0, total_frames=0)
    (root / "meta" / "info.json").write_text(json.dumps(info))
    return str(root)
