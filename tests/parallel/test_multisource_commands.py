"""Every data command reads a directory or glob of files as one source, the way ``stats`` does.

``build-dp --coverage``, ``train``, ``re-horizon --on`` and ``convert`` take
the same directory: a truncated file in the middle, a file of another action
dimension and one at another rate are each named in one line; without
``--skip-bad`` the run stops before anything is written, with it they are
skipped and counted, and ``--json`` is the same for ``--workers 1`` and 2.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fasttok.readers import open_source
from fasttok.testing.data import sine_episodes

BAD = {"run1b.npz": "cannot be read", "run1c.npz": "has action dimension 5, the others 4",
       "run1d.npz": "has rate 30.0 Hz"}


def _log(path: Path, seed: int, d: int = 4, fps: float = 10.0) -> list[np.ndarray]:
    eps = sine_episodes(np.random.default_rng(seed), 4, d, lo=30, hi=70)
    np.savez(path, actions=np.concatenate(eps), episode_ends=np.cumsum([len(e) for e in eps]), fps=np.array(fps),
             tasks=np.array([f"task {seed} {i}" for i in range(len(eps))]))
    return eps


@pytest.fixture()
def logs(tmp_path):
    """logs/: run0..run2.npz (4-d, 10 Hz) and, sorted between them, a truncated file, a 5-d one, a 30 Hz one."""
    root = tmp_path / "logs"
    root.mkdir()
    good = [e for i in range(3) for e in _log(root / f"run{i}.npz", i)]
    raw = (root / "run1.npz").read_bytes()
    (root / "run1b.npz").write_bytes(raw[: len(raw) // 2])
    _log(root / "run1c.npz", 7, d=5)
    _log(root / "run1d.npz", 8, fps=30.0)
    return root, good


def _args(cmd: str, src: Path, out: Path) -> list:
    return {
        "build-dp": ["build-dp", "--coverage", src, "--auto-B", "0.99", "--horizon", "500ms", "-o", out],
        "train": ["train", src, "--horizon", "500ms", "--vocab-size", "300", "-o", out],
        "re-horizon": ["re-horizon", "fast-plus", "--horizon", "500ms", "--on", src, "-o", out],
        "convert": ["convert", src, "-o", out, "--data-file-size-mb", "0.01"],
    }[cmd]


def _comparable(doc: dict) -> dict:
    """The JSON without the keys that name the output, the time or the workers."""
    doc = json.loads(json.dumps(doc))
    for key in ("engine", "output", "build_time_s"):
        doc.pop(key, None)
    if "result" in doc:
        doc["result"].pop("path", None)
    return doc


@pytest.mark.parametrize("cmd", ["build-dp", "train", "re-horizon", "convert"])
def test_bad_files_stop_every_command_before_it_writes(run_cli, logs, tmp_path, cmd):
    root, _ = logs
    out = tmp_path / "out"
    code, stdout, err = run_cli(*_args(cmd, root, out), "--json")
    assert code == 2 and stdout == ""
    for name, why in BAD.items():
        assert sum(1 for line in err.splitlines() if name in line and why in line) == 1, (name, err)
    assert "fasttok: error: 3 of 6 file(s)" in err and "--skip-bad" in err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["logs"]  # nothing half-written


@pytest.mark.parametrize("cmd", ["build-dp", "train", "convert"])
def test_skip_bad_skips_and_counts_and_json_is_equal_for_1_and_2_workers(run_cli, logs, tmp_path, cmd):
    root, _ = logs
    docs = {}
    for w in ("1", "2"):
        code, stdout, err = run_cli(*_args(cmd, root, tmp_path / f"w{w}"), "--skip-bad", "--workers", w, "--json")
        assert code == 0, err
        assert all(f"skipped {root / name}" in err for name in BAD)
        docs[w] = json.loads(stdout)
    files = docs["1"]["source"]["files"] if cmd == "convert" else docs["1"]["files"]
    assert (files["n_files"], files["n_used"], files["n_skipped"]) == (6, 3, 3)
    assert [Path(f["path"]).name for f in files["skipped"]] == sorted(BAD)
    assert _comparable(docs["1"]) == _comparable(docs["2"])


def test_convert_of_a_directory_keeps_every_episode_and_task_in_order(run_cli, logs, tmp_path):
    root, good = logs
    for w in ("1", "2"):
        out = tmp_path / f"ds{w}"
        code, _, err = run_cli("convert", str(root / "run[0-2].npz"), "-o", out, "--workers", w,
                               "--data-file-size-mb", "0.01")
        assert code == 0, err
        eps = open_source(out)
        assert eps.fps == 10.0 and eps.tasks == tuple(f"task {s} {i}" for s in range(3) for i in range(4))
        assert len(list(eps)) == len(good)
        for a, b in zip(eps, good, strict=True):
            np.testing.assert_array_equal(a, b.astype(np.float32))


def test_re_horizon_on_a_directory_equals_the_concatenated_file(run_cli, logs, tmp_path):
    root, good = logs
    whole = tmp_path / "whole.npz"
    np.savez(whole, actions=np.concatenate(good), episode_ends=np.cumsum([len(e) for e in good]), fps=np.array(10.0))
    code, out_many, err = run_cli(*_args("re-horizon", root, tmp_path / "a"), "--skip-bad", "--json")
    assert code == 0, err
    code, out_one, err = run_cli(*_args("re-horizon", whole, tmp_path / "b"), "--json")
    assert code == 0, err
    many, one = json.loads(out_many), json.loads(out_one)
    for a, b in zip(many["results"], one["results"], strict=True):
        for key in ("n_episodes", "n_chunks", "histogram", "mse_per_dim", "token_length"):
            assert a[key] == b[key], key


def test_skip_bad_on_a_single_file_is_refused(run_cli, logs, tmp_path):
    root, _ = logs
    code, _, err = run_cli("train", root / "run0.npz", "--horizon", "500ms", "-o", tmp_path / "t", "--skip-bad")
    assert code == 2 and "--skip-bad applies to a directory or glob" in err


def test_a_shard_across_files_opens_only_its_files_and_equals_the_whole_subset(logs):
    from fasttok.readers import ReadOptions, open_subset

    root, good = logs
    files = tuple((str(root / f"run{i}.npz"), 4) for i in range(3))
    options = ReadOptions(files=files)
    whole = open_source(str(root), options)
    assert (whole.n_episodes, whole.n_steps) == (12, sum(len(e) for e in good))
    assert whole.episode_lengths == tuple(len(e) for e in good)
    assert [b.shape[0] for _, b in whole.iter_blocks(10**6)] == [len(e) for e in good]
    positions = [2, 3, 9]  # files 0 and 2 only
    shard = open_subset(str(root), options, positions)
    assert shard.tasks == ("task 0 2", "task 0 3", "task 2 1") and shard.n_episodes == 3
    for a, p in zip(shard, positions, strict=True):
        np.testing.assert_array_equal(a, good[p])
    assert [n for n, _ in shard.iter_blocks(16)][-1] == 2  # episodes numbered 0..2 across the files
    sub = whole.subset(positions, "shard")
    assert [r.task for r in shard.iter_records()] == [r.task for r in sub.iter_records()]
    (root / "run1.npz").unlink()  # the shard never opens the file it does not need
    assert len(list(open_subset(str(root), options, positions))) == 3


@pytest.mark.parametrize("cmd", ["stats", "convert"])
def test_a_directory_is_listed_once_per_run(run_cli, logs, tmp_path, monkeypatch, cmd):
    from fasttok import multisource

    root, _ = logs
    calls: list[str] = []
    real = multisource.expand

    def counted(path):
        calls.append(str(path))
        return real(path)

    monkeypatch.setattr(multisource, "expand", counted)
    args = ["stats", root, "--horizon", "500ms"] if cmd == "stats" else _args(cmd, root, tmp_path / "out")
    code, _, err = run_cli(*args, "--skip-bad", "--json")
    assert code == 0, err
    assert calls == [str(root)]  # checked and opened from one listing
