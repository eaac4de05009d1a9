"""Atomic artifacts: never replace a directory fasttok did not write; ordinary permissions."""

import os
import stat

import pytest

from fasttok.artifacts import DIR_MODE, FILE_MODE, atomic_directory, write_bytes_atomic
from fasttok.errors import ArtifactError


def test_refuses_to_replace_a_foreign_directory(tmp_path, run_cli):
    d = tmp_path / "mine"
    d.mkdir()
    (d / "file.txt").write_text("keep")
    from fasttok.constraints.tables import CONSTRAINTS_DIR

    with pytest.raises(ArtifactError, match="refusing"):
        with atomic_directory(d, CONSTRAINTS_DIR):
            pass
    assert (d / "file.txt").read_text() == "keep"
    code, _, err = run_cli("build-dp", "--B", "20", "--steps", "6", "--action-dim", "8", "-o", d)
    assert code == 2 and "refusing" in err and (d / "file.txt").exists()


def test_a_marker_file_alone_does_not_make_a_directory_ours(tmp_path, run_cli):
    import json
    import shutil

    from fasttok.tokenizer import FastTokenizer

    # a Hugging Face download has processor_config.json but no fasttok provenance
    hf = tmp_path / "hf-download"
    shutil.copytree(FastTokenizer.load("fast-plus").path, hf)
    code, _, err = run_cli("re-horizon", "fast-plus", "--horizon", "6", "--action-dim", "4", "-o", hf)
    assert code == 2 and "refusing" in err and (hf / "NOTICE").exists()
    # a web app folder with a manifest.json of its own
    web = tmp_path / "webapp"
    web.mkdir()
    (web / "manifest.json").write_text("{}")
    (web / "index.html").write_text("x")
    code, _, err = run_cli("build-dp", "--B", "20", "--steps", "6", "--action-dim", "4", "-o", web)
    assert code == 2 and (web / "index.html").exists()
    # fasttok's own artifact with a user's file added is not replaced either
    out = tmp_path / "dp"
    assert run_cli("build-dp", "--B", "20", "--steps", "6", "--action-dim", "4", "-o", out)[0] == 0
    (out / "notes.txt").write_text("mine")
    code, _, err = run_cli("build-dp", "--B", "20", "--steps", "6", "--action-dim", "4", "-o", out)
    assert code == 2 and "notes.txt" in err and (out / "notes.txt").exists()
    assert json.loads((out / "manifest.json").read_text())["kind"] == "fasttok-constraints"


def test_train_refuses_a_foreign_output_before_any_work(tmp_path, run_cli, episodes_npz):
    path, _ = episodes_npz
    d = tmp_path / "foreign"
    d.mkdir()
    (d / "keep.txt").write_text("x")
    code, _, err = run_cli("train", path, "--horizon", "8", "-o", d)
    assert code == 2 and "refusing" in err and "normalization" not in err


def test_replaces_its_own_kind_and_empty_directories(tmp_path, run_cli):
    out = tmp_path / "dp"
    for _ in range(2):  # the second run replaces the first one's artifact
        code, _, err = run_cli("build-dp", "--B", "20", "--steps", "6", "--action-dim", "8", "-o", out)
        assert code == 0, err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run_cli("build-dp", "--B", "20", "--steps", "6", "--action-dim", "8", "-o", empty)[0] == 0


def test_failed_block_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_directory(tmp_path / "x") as tmp:
            (tmp / "half").write_text("written")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_artifacts_have_ordinary_permissions(tmp_path, run_cli):
    out = tmp_path / "dp"
    assert run_cli("build-dp", "--B", "20", "--steps", "6", "--action-dim", "8", "-o", out)[0] == 0
    for p in [out, *out.iterdir()]:
        mode = stat.S_IMODE(os.stat(p).st_mode)
        assert mode == (FILE_MODE if p.is_file() else DIR_MODE), (p, oct(mode))
        assert mode & stat.S_IRGRP  # readable by others, like any file the user writes
    write_bytes_atomic(tmp_path / "f.bin", b"x")
    assert stat.S_IMODE(os.stat(tmp_path / "f.bin").st_mode) == FILE_MODE
    with pytest.raises(ArtifactError, match="directory"):
        write_bytes_atomic(tmp_path, b"x")
