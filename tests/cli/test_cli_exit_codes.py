"""Exit codes under Ctrl-C and bad files: 130 with ``fasttok: interrupted``; 2 with the file named."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import LEROBOT_V3
from rich.progress import Progress

ROOT = Path(__file__).resolve().parents[2]
FAST_PLUS = ROOT / "fasttok" / "resources" / "fast-plus"


def _no_leftovers(folder: Path, keep: set[str]) -> list[str]:
    """Names in ``folder`` other than ``keep``: partial outputs or temp files an interrupted write left."""
    return sorted(p.name for p in folder.iterdir() if p.name not in keep)


# ---------------------------------------------------------------- Ctrl-C


def test_sigint_during_stats_exits_130_and_writes_no_plot(tmp_path: Path):
    """A real SIGINT to a running ``fasttok stats``: exit 130, one line, no plot or temp file left."""
    rng = np.random.default_rng(0)
    n_eps, steps, d = 600, 1000, 7  # ~600k windows: seconds of encoding even with the fastest engine
    actions = np.cumsum(rng.normal(0, 0.05, size=(n_eps * steps, d)), axis=0)
    src = tmp_path / "big.npz"
    np.savez(src, actions=actions, episode_ends=np.arange(1, n_eps + 1) * steps, fps=np.float64(50.0))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "cli")]), "NO_COLOR": "1"}
    # A shell gives a foreground command SIGINT's default action, but a background job of a non-interactive
    # shell (as some CI runners start the suite) inherits it *ignored*: restore the default in the child first.
    argv = ["fasttok", "stats", str(src), "--horizon", "20steps", "--plot", str(tmp_path / "lengths.png")]
    boot = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            f"sys.argv = {argv!r}; runpy.run_module('fasttok_cli.app', run_name='__main__')")
    proc = subprocess.Popen(
        [sys.executable, "-c", boot],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path,
    )
    seen = []
    deadline = time.monotonic() + 120
    for line in proc.stderr:  # the line printed right before the encoding loop starts
        seen.append(line)
        if "normalization from" in line or time.monotonic() > deadline:
            break
    assert any("normalization from" in s for s in seen), seen
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    err = "".join(seen) + err
    assert proc.returncode == 130, err
    assert err.rstrip().endswith("fasttok: interrupted")
    assert "Traceback" not in err and "aborted" not in err
    assert _no_leftovers(tmp_path, {"big.npz"}) == []


def test_ctrl_c_while_converting_leaves_no_partial_dataset(tmp_path: Path, run_cli, monkeypatch):
    """KeyboardInterrupt raised from the progress hook after 3 episodes: 130, no output, no temp directory."""
    calls = {"n": 0}
    original = Progress.update

    def interrupting_update(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Progress, "update", interrupting_update)
    out_dir = tmp_path / "out"
    code, stdout, err = run_cli("convert", LEROBOT_V3, "-o", out_dir)
    assert calls["n"] == 3
    assert code == 130, err
    assert err.strip().splitlines()[-1] == "fasttok: interrupted"
    assert stdout == ""
    assert _no_leftovers(tmp_path, set()) == []


@pytest.mark.parametrize("where", ["while evaluating", "while saving"])
def test_ctrl_c_in_train_leaves_no_tokenizer_directory(episodes_npz, tmp_path: Path, run_cli, monkeypatch, where):
    """KeyboardInterrupt after the BPE is trained, or halfway through writing the directory: 130, nothing left."""
    from fasttok.normalize import NormStats
    from fasttok_cli import console

    if where == "while evaluating":
        say = console.info

        def interrupting_info(message: str) -> None:
            if "evaluating on training episodes" in message:
                raise KeyboardInterrupt
            say(message)

        monkeypatch.setattr(console, "info", interrupting_info)
    else:
        def interrupting_save(self, path):
            assert Path(path).parent.name.endswith(".tmp")  # inside the temporary directory
            raise KeyboardInterrupt

        monkeypatch.setattr(NormStats, "save", interrupting_save)
    src, _ = episodes_npz
    work = tmp_path / "work"
    work.mkdir()
    code, stdout, err = run_cli("train", src, "--horizon", "10steps", "--vocab-size", "300", "-o", work / "tok")
    assert code == 130, err
    assert err.strip().splitlines()[-1] == "fasttok: interrupted" and stdout == ""
    assert _no_leftovers(work, set()) == []


def test_an_unexpected_eoferror_is_an_internal_error_not_an_interrupt(tmp_path: Path, run_cli, monkeypatch):
    """typer turns EOFError into Abort; fasttok has no prompts, so that is exit 1, never 130 or 'aborted'."""
    import fasttok.readers as readers

    def ends_early(path, options=None, **kwargs):
        raise EOFError("no data left")

    monkeypatch.setattr(readers, "open_source", ends_early)
    monkeypatch.setattr("fasttok_cli.source_options.open_source", ends_early)
    np.save(tmp_path / "a.npy", np.zeros((10, 2)))
    code, _, err = run_cli("stats", tmp_path / "a.npy")
    assert code == 1
    assert err.strip() == "fasttok: internal error: EOFError: no data left (rerun with -vv for a traceback)"


def test_typer_exit_code_is_passed_on(run_cli):
    code, out, _ = run_cli("--version")
    assert code == 0 and out.startswith("fasttok ")


# ---------------------------------------------------------------- bad files → exit 2, file named


def _one_error_line(err: str) -> str:
    lines = [line for line in err.strip().splitlines() if line.startswith("fasttok:")]
    assert len(lines) == 1, err
    assert lines[0].startswith("fasttok: error: "), err
    assert "Traceback" not in err and "internal error" not in err and "aborted" not in err
    return lines[0]


@pytest.mark.parametrize("content", ["zero-bytes", "zero-length-array"])
def test_empty_npy(tmp_path: Path, run_cli, content: str):
    path = tmp_path / "empty.npy"
    if content == "zero-bytes":
        path.write_bytes(b"")
    else:
        np.save(path, np.zeros((0,)))
    code, _, err = run_cli("stats", path)
    assert code == 2
    assert str(path.name) in _one_error_line(err)


def test_truncated_parquet_in_lerobot_dataset(tmp_path: Path, run_cli):
    ds = tmp_path / "ds"
    shutil.copytree(LEROBOT_V3, ds)
    data = next((ds / "data").rglob("*.parquet"))
    blob = data.read_bytes()
    data.write_bytes(blob[: len(blob) // 2])
    code, _, err = run_cli("stats", ds)
    assert code == 2
    line = _one_error_line(err)
    assert str(data) in line and "parquet" in line


def _tokenizer_copy(tmp_path: Path) -> Path:
    tok = tmp_path / "tok"
    shutil.copytree(FAST_PLUS, tok)
    return tok


def test_tokenizer_json_cut_mid_character(tmp_path: Path, run_cli):
    tok = _tokenizer_copy(tmp_path)
    blob = (tok / "tokenizer.json").read_bytes()
    lead = next(i for i, b in enumerate(blob) if b >= 0xC0)  # the first byte of a multi-byte character
    (tok / "tokenizer.json").write_bytes(blob[: lead + 1])
    code, _, err = run_cli("info", tok)
    assert code == 2
    line = _one_error_line(err)
    assert str(tok / "tokenizer.json") in line and "UTF-8" in line


def _edit_config(tok: Path, **changes) -> Path:
    path = tok / "processor_config.json"
    config = json.loads(path.read_text())
    config.update(changes)
    path.write_text(json.dumps(config))
    return path


@pytest.mark.parametrize(
    "changes, words",
    [
        ({"scale": "ten"}, ["'scale'", "'ten'"]),
        ({"min_token": 1.5}, ["'min_token'"]),
        ({"time_horizon": 0}, ["'time_horizon'"]),
        ({"fasttok": {"format": 99}}, ["fasttok.format", "99"]),
        ({"fasttok": "yes"}, ["'fasttok'"]),
    ],
)
def test_processor_config_with_wrong_types(tmp_path: Path, run_cli, changes: dict, words: list[str]):
    tok = _tokenizer_copy(tmp_path)
    config = _edit_config(tok, **changes)
    code, _, err = run_cli("info", tok)
    assert code == 2
    line = _one_error_line(err)
    assert str(config) in line
    for word in words:
        assert word in line


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "0", "-5"])
def test_bad_fps_values(episodes_npz, run_cli, value: str):
    path, _ = episodes_npz
    code, _, err = run_cli("stats", path, "--fps", value)
    assert code == 2
    assert "--fps" in _one_error_line(err)


@pytest.mark.parametrize("value", ["nan", "inf", "0"])
def test_bad_fps_without_a_source(tmp_path: Path, run_cli, value: str):
    code, _, err = run_cli("re-horizon", "fast-plus", "--horizon", "400ms", "--fps", value, "-o", tmp_path / "t")
    assert code == 2
    assert "--fps" in _one_error_line(err)
    assert not (tmp_path / "t").exists()


@pytest.mark.parametrize("value", ["0", "-3"])
def test_info_horizon_steps_must_be_positive(run_cli, value: str):
    code, out, err = run_cli("info", "fast-plus", "--horizon-steps", value)
    assert code == 2 and out == ""
    assert "--horizon-steps" in _one_error_line(err)
