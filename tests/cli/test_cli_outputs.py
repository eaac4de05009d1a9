"""Output locations are checked before any work, and fasttok replaces only files it wrote."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import LEROBOT_V3

from fasttok.outputs import check_output
from fasttok.plots import PLOT_FILE, PLOT_MARKER
from fasttok.tokenizer import TOKENIZER_DIR
from fasttok.writers.npz import NPZ_FILE, is_fasttok_npz


def _error(err: str) -> str:
    lines = [line for line in err.strip().splitlines() if line.startswith("fasttok:")]
    assert len(lines) == 1 and lines[0].startswith("fasttok: error: "), err
    assert "source:" not in err, "a source was read before the output was checked"
    return lines[0]


# ---------------------------------------------------------------- convert -o FILE.npz


def test_convert_refuses_to_replace_a_foreign_npz(tmp_path: Path, run_cli):
    theirs = tmp_path / "theirs.npz"
    np.savez(theirs, actions=np.ones((5, 2)))
    before = theirs.read_bytes()
    code, _, err = run_cli("convert", LEROBOT_V3, "-o", theirs)
    assert code == 2
    line = _error(err)
    assert str(theirs) in line and "refusing to replace" in line
    assert theirs.read_bytes() == before


def test_convert_replaces_its_own_npz(tmp_path: Path, run_cli):
    out = tmp_path / "ours.npz"
    assert run_cli("convert", LEROBOT_V3, "-o", out)[0] == 0
    assert is_fasttok_npz(out)
    with np.load(out) as z:  # the mark is a plain string member, no pickle
        assert "fasttok_version" in str(z["fasttok"])
    code, _, err = run_cli("convert", LEROBOT_V3, "-o", out, "--dims", "0:2")
    assert code == 0, err
    with np.load(out) as z:
        assert z["actions"].shape[1] == 2
    code, out_text, _ = run_cli("stats", out, "--horizon", "4steps", "--json")
    assert code == 0  # fasttok's own npz still reads back


# ---------------------------------------------------------------- --plot


def test_plot_format_follows_the_extension(tmp_path: Path, run_cli):
    magic = {"png": b"\x89PNG", "svg": b"<?xml", "pdf": b"%PDF"}
    for ext, head in magic.items():
        plot = tmp_path / f"lengths.{ext}"
        code, _, err = run_cli("stats", LEROBOT_V3, "--horizon", "8steps", "--plot", plot)
        assert code == 0, err
        data = plot.read_bytes()
        assert data.startswith(head) and PLOT_MARKER.encode() in data


@pytest.mark.parametrize("name", ["lengths.jpg", "lengths", "lengths.png.txt"])
def test_plot_with_another_extension_is_refused_at_once(tmp_path: Path, run_cli, name: str):
    code, _, err = run_cli("stats", tmp_path / "missing.npz", "--plot", tmp_path / name)
    assert code == 2
    line = _error(err)
    assert "--plot" in line and ".png, .svg or .pdf" in line
    assert not (tmp_path / name).exists()


def test_plot_never_replaces_a_file_fasttok_did_not_write(tmp_path: Path, run_cli):
    theirs = tmp_path / "figure.png"
    theirs.write_bytes(b"\x89PNG\r\n\x1a\n not from fasttok")
    code, _, err = run_cli("stats", LEROBOT_V3, "--plot", theirs)
    assert code == 2
    assert "not a plot written by fasttok" in _error(err)
    assert theirs.read_bytes() == b"\x89PNG\r\n\x1a\n not from fasttok"


def test_plot_replaces_its_own_plot(tmp_path: Path, run_cli):
    plot = tmp_path / "lengths.png"
    assert run_cli("stats", LEROBOT_V3, "--horizon", "8steps", "--plot", plot)[0] == 0
    first = plot.read_bytes()
    assert run_cli("stats", LEROBOT_V3, "--horizon", "16steps", "--plot", plot)[0] == 0
    assert plot.read_bytes() != first and PLOT_FILE.is_ours(plot)


# ---------------------------------------------------------------- locations, before any work


def _bad_locations(tmp_path: Path) -> dict[str, Path]:
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    return {
        "proc": Path("/proc/self/fasttok-out"),
        "dev": Path("/dev/fasttok-out"),
        "missing parent": tmp_path / "no" / "such" / "folder" / "out",
        "parent is a file": a_file / "out",
    }


_WORDS = {"proc": "/proc", "dev": "/dev", "missing parent": "does not exist", "parent is a file": "not a folder"}


@pytest.mark.parametrize("where", list(_WORDS))
@pytest.mark.parametrize(
    "command",
    [
        ["convert", "{src}", "-o", "{out}.npz"],
        ["convert", "{src}", "-o", "{out}"],
        ["train", "{src}", "-o", "{out}"],
        ["re-horizon", "fast-plus", "--horizon", "6steps", "--on", "{src}", "-o", "{out}"],
        ["build-dp", "--B", "20", "--coverage", "{src}", "--horizon", "6steps", "-o", "{out}"],
        ["stats", "{src}", "--plot", "{out}.png"],
    ],
    ids=["convert-npz", "convert-lerobot", "train", "re-horizon", "build-dp", "stats-plot"],
)
def test_bad_output_location_fails_before_reading(tmp_path: Path, run_cli, command: list[str], where: str):
    """The source is a cut .npy that would fail when read: the output's line must come first."""
    src = tmp_path / "cut.npy"
    src.write_bytes(b"\x93NUMPY")  # a reader would refuse this file, but only once it got there
    out = _bad_locations(tmp_path)[where]
    args = [a.format(src=src, out=out) for a in command]
    code, stdout, err = run_cli(*args)
    assert code == 2 and stdout == ""
    line = _error(err)
    assert _WORDS[where] in line and "cut.npy" not in line


def test_check_output_refuses_a_foreign_directory_and_probes_writability(tmp_path: Path):
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "cat.jpg").write_bytes(b"meow")
    from fasttok.errors import ArtifactError

    with pytest.raises(ArtifactError, match="refusing to replace"):
        check_output(foreign, "-o", directory=TOKENIZER_DIR)
    with pytest.raises(ArtifactError, match="is a directory"):
        check_output(foreign, "-o", file=NPZ_FILE)
    assert check_output(tmp_path / "new.npz", "-o", file=NPZ_FILE) == tmp_path / "new.npz"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["photos"]  # the write probe left nothing
