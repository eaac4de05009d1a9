"""A directory or glob of files as one source: aggregated, bad files named, skipped with --skip-bad or refused."""

from __future__ import annotations

import json

import numpy as np
from conftest import LEROBOT_V3

from fasttok.testing.data import sine_episodes


def _log(path, seed: int, d: int = 4, fps: float = 10.0):
    eps = sine_episodes(np.random.default_rng(seed), 4, d, lo=20, hi=70)
    np.savez(path, actions=np.concatenate(eps), episode_ends=np.cumsum([len(e) for e in eps]), fps=np.array(fps))
    return eps


def _stats(run_cli, *args):
    code, out, err = run_cli("stats", *args, "--horizon", "500ms", "--json")
    return code, (json.loads(out) if out else None), err


def test_a_directory_of_logs_is_one_source_equal_to_the_concatenated_episodes(run_cli, tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    eps = [e for i in range(3) for e in _log(logs / f"run{i}.npz", i)]
    whole = tmp_path / "whole.npz"
    np.savez(whole, actions=np.concatenate(eps), episode_ends=np.cumsum([len(e) for e in eps]), fps=np.array(10.0))
    code, many, err = _stats(run_cli, logs)
    assert code == 0, err
    code, one, _ = _stats(run_cli, whole)
    a, b = many["results"][0], one["results"][0]
    assert a["source_info"]["files"] == {"n_files": 3, "n_used": 3, "n_skipped": 0, "skipped": []}
    for key in ("n_episodes", "n_chunks", "histogram", "mse_per_dim", "max_abs_error", "token_length"):
        assert a[key] == b[key], key
    code, globbed, _ = _stats(run_cli, str(logs / "run[01].npz"))
    assert code == 0 and globbed["results"][0]["n_episodes"] == 8


def test_bad_files_stop_the_run_before_any_output_or_are_skipped_and_counted(run_cli, tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    for i in range(3):
        _log(logs / f"run{i}.npz", i)
    raw = (logs / "run1.npz").read_bytes()
    (logs / "run1b.npz").write_bytes(raw[: len(raw) // 2])  # truncated, in the middle of the sorted files
    _log(logs / "run1c.npz", 7, d=5)
    _log(logs / "run1d.npz", 8, fps=30.0)
    code, out, err = _stats(run_cli, logs)
    assert code == 2 and out is None
    lines = err.splitlines()
    assert any("run1b.npz cannot be read" in line for line in lines)
    assert any("run1c.npz has action dimension 5, the others 4" in line for line in lines)
    assert any("run1d.npz has rate 30.0 Hz" in line for line in lines)
    assert "fasttok: error: 3 of 6 file(s)" in err and "--skip-bad" in err
    for workers in ("1", "2"):
        code, res, err = _stats(run_cli, logs, "--skip-bad", "--workers", workers)
        assert code == 0, err
        files = res["results"][0]["source_info"]["files"]
        assert (files["n_used"], files["n_skipped"]) == (3, 3)
        assert [f["path"].rsplit("/", 1)[1] for f in files["skipped"]] == ["run1b.npz", "run1c.npz", "run1d.npz"]
        assert res["results"][0]["n_episodes"] == 12
        res.pop("engine", None)
        if workers == "1":
            first = res
    assert res == first


def test_a_lerobot_dataset_directory_stays_one_dataset(run_cli):
    code, res, err = _stats(run_cli, LEROBOT_V3)
    assert code == 0, err
    assert "files" not in res["results"][0]["source_info"]


def test_a_glob_matching_nothing_is_one_line(run_cli, tmp_path):
    code, out, err = _stats(run_cli, str(tmp_path / "*.mcap"))
    assert code == 2 and out is None and "names no readable source file" in err


def test_a_directory_of_npy_episodes_in_groups_equals_the_npz_and_names_bad_files(run_cli, tmp_path, monkeypatch):
    """Many small .npy files are scanned and measured in groups of files (not one task per file); the result
    equals the same episodes in one .npz for 1 and 2 workers, and bad files are still named one per line."""
    from fasttok import multisource

    monkeypatch.setattr(multisource, "GROUP_STEPS", 300)  # ~6 files per task
    monkeypatch.setattr(multisource, "SCAN_GROUP_FILES", 7)
    eps = sine_episodes(np.random.default_rng(5), 30, 3, lo=30, hi=80)
    logs = tmp_path / "eps"
    logs.mkdir()
    for i, e in enumerate(eps):
        np.save(logs / f"e{i:03d}.npy", e)
    raw = (logs / "e010.npy").read_bytes()
    (logs / "e010b.npy").write_bytes(raw[: len(raw) - 16])  # cut short, in the middle
    (logs / "e020b.npy").write_bytes(b"")  # empty
    np.save(logs / "e025b.npy", np.zeros((50, 4)))  # another action dimension
    whole = tmp_path / "whole.npz"
    np.savez(whole, actions=np.concatenate(eps), episode_ends=np.cumsum([len(e) for e in eps]), fps=np.array(10.0))
    code, one, err = _stats(run_cli, whole)
    assert code == 0, err
    code, out, err = _stats(run_cli, logs, "--fps", "10")
    assert code == 2 and out is None and "3 of 33 file(s)" in err
    assert any("e010b.npy cannot be read" in line and "cut short" in line for line in err.splitlines())
    assert any("e020b.npy cannot be read" in line and "empty" in line for line in err.splitlines())
    assert any("e025b.npy has action dimension 4, the others 3" in line for line in err.splitlines())
    from fasttok.parallel.engine import Runner

    sizes: list[int] = []
    imap = Runner.imap

    def counted(self, tasks, on_done=None):
        sizes.append(len(tasks))
        return imap(self, tasks, on_done)

    monkeypatch.setattr(Runner, "imap", counted)
    got = []
    for workers in ("1", "2"):
        code, res, err = _stats(run_cli, logs, "--fps", "10", "--skip-bad", "--workers", workers)
        assert code == 0, err
        r = res["results"][0]
        assert r["source_info"]["files"]["n_used"] == 30 and r["n_episodes"] == 30
        got.append({k: v for k, v in r.items() if k not in ("label", "source", "source_info", "fps_source")})
    ref = {k: v for k, v in one["results"][0].items() if k not in ("label", "source", "source_info", "fps_source")}
    assert got[0] == got[1] == ref
    assert sizes and max(sizes) <= 8  # scan, quantile and stats passes: groups of files, not 33 tasks


def test_files_are_cut_into_contiguous_balanced_groups():
    from fasttok.multisource import contiguous_groups, file_groups

    weights = [350, 10, 400, 200, 500, 300, 250, 1, 1, 450]
    for n in (1, 2, 3, 4, 10, 20):
        groups = contiguous_groups(weights, n)
        assert groups[0][0] == 0 and groups[-1][1] == len(weights) and len(groups) <= n
        assert all(a < b for a, b in groups) and all(g[1] == h[0] for g, h in zip(groups, groups[1:]))
    assert len(contiguous_groups(weights, 3)) == 3 and max(sum(weights[a:b]) for a, b in contiguous_groups(weights, 3)) < 1300
    files = [(f"f{i}.npy", 1) for i in range(100)]
    groups = file_groups(files, [350] * 100, workers=2)
    assert len(groups) == 8 and [f for g in groups for f in g] == files
