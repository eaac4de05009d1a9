"""CLI: train, re-horizon, info, inspect, stats — results, artifacts and one-line errors (exit 2)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import LEROBOT_V3

from fasttok.tokenizer import FastTokenizer

SAMPLES = Path(__file__).parents[2] / "datasets" / "samples"


def one_line_error(err: str) -> bool:
    """Exactly one error line (the last line of stderr), no traceback."""
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("fasttok: error:")]
    return len(errors) == 1 and lines[-1] == errors[0] and "Traceback" not in err


def one_result(out: str) -> dict:
    """The only result of a --json document that holds several: {"format": 1, "results": [r]}."""
    doc = json.loads(out)
    assert doc["format"] == 1 and len(doc["results"]) == 1
    return doc["results"][0]


def test_version_and_help(run_cli):
    code, out, _ = run_cli("--version")
    assert code == 0 and out.startswith("fasttok ")
    for cmd in ("train", "re-horizon", "stats", "info", "inspect"):
        code, out, _ = run_cli(cmd, "--help")
        assert code == 0 and "Usage" in out
    code, out, _ = run_cli("stats", "--help")
    assert "400ms" in out and "steps" in out


def test_train_writes_a_loadable_tokenizer_with_provenance(run_cli, episodes_npz, tmp_path):
    path, _ = episodes_npz
    out = tmp_path / "tok"
    code, stdout, err = run_cli("train", path, "--horizon", "100ms", "--vocab-size", "400", "-o", out, "--json")
    assert code == 0, err
    summary = json.loads(stdout)
    assert summary["format"] == 1 and summary["output"] == str(out) and summary["horizon"] == "100ms"
    train, val = summary["results"]
    assert (train["split"], val["split"]) == ("train", "held_out") and summary["n_held_out_episodes"] >= 2
    assert train["horizon_steps"] == summary["horizon_steps"] == 8 and val["n_episodes"] >= 2
    assert val["decode_failures"] == 0 and val["mse"] < 1e-2
    cfg = json.loads((out / "processor_config.json").read_text())
    assert cfg["time_horizon"] == 8 and cfg["action_dim"] == 7
    assert cfg["fasttok"]["seed"] == 0 and "train" in cfg["fasttok"]["command_line"]
    assert (out / "norm_stats.json").is_file()
    tok = FastTokenizer.load(out)
    assert tok.norm_stats is not None and tok.norm_stats.dim == 7
    from transformers import PreTrainedTokenizerFast

    ref = PreTrainedTokenizerFast(tokenizer_file=str(out / "tokenizer.json"))
    assert ref.vocab_size == tok.vocab_size
    # deterministic: same inputs, same tokenizer
    out2 = tmp_path / "tok2"
    assert run_cli("train", path, "--horizon", "100ms", "--vocab-size", "400", "-o", out2)[0] == 0
    assert (out / "tokenizer.json").read_bytes() == (out2 / "tokenizer.json").read_bytes()


def test_train_on_lerobot_fixture_reports_both_splits(run_cli, tmp_path):
    code, stdout, err = run_cli("train", LEROBOT_V3, "--horizon", "8steps", "--vocab-size", "300", "-o", tmp_path / "t")
    assert code == 0, err
    assert "train episodes" in stdout and "held-out episodes" in stdout


def test_train_bad_inputs(run_cli, tmp_path):
    code, _, err = run_cli("train", tmp_path / "missing.npz", "-o", tmp_path / "x")
    assert code == 2 and one_line_error(err)
    bad = tmp_path / "nan.npz"
    a = np.zeros((100, 3))
    a[10, 1] = np.nan
    np.savez(bad, episode_0=a, fps=np.array(10.0))
    code, _, err = run_cli("train", bad, "--horizon", "4steps", "--strict", "-o", tmp_path / "x")
    assert code == 2 and one_line_error(err) and "nan" in err.lower()
    rateless = tmp_path / "rateless.npz"  # --fps gives a rate only where the file records none
    np.savez(rateless, episode_0=np.zeros((100, 3)))
    code, _, err = run_cli("train", rateless, "--horizon", "400ms", "--fps", "16", "-o", tmp_path / "x")
    assert code == 2 and "6.4 steps" in err
    assert not (tmp_path / "x").exists()  # nothing half-written


def test_re_horizon_side_by_side(run_cli, tmp_path):
    out = tmp_path / "fp400"
    code, stdout, err = run_cli("re-horizon", "fast-plus", "--horizon", "400ms", "--on", SAMPLES / "metaworld-demo.npz",
                                "-o", out, "--json")
    assert code == 0, err
    rep = json.loads(stdout)
    assert rep["format"] == 1 and rep["output"] == str(out) and rep["horizon"] == "400ms" and rep["horizon_steps"] == 32
    old, new = rep["results"]
    assert (old["horizon_steps"], new["horizon_steps"]) == (80, 32)
    assert new["token_length"]["mean"] < old["token_length"]["mean"]
    assert 1e-4 < new["mse"] < 2e-3 and 1e-4 < old["mse"] < 2e-3
    tok = FastTokenizer.load(out)
    assert (tok.time_horizon, tok.action_dim) == (32, 4)
    assert tok.sha256 == FastTokenizer.load("fast-plus").sha256  # merges unchanged
    assert tok.norm_stats is not None  # computed from --on, saved alongside


def test_re_horizon_retrain_adds_a_column(run_cli, tmp_path):
    code, stdout, err = run_cli("re-horizon", "fast-plus", "--horizon", "100ms", "--on", SAMPLES / "metaworld-demo.npz",
                                "--retrain", "--vocab-size", "400", "-o", tmp_path / "rt", "--json")
    assert code == 0, err
    rep = json.loads(stdout)
    labels = [r["label"] for r in rep["results"]]
    assert {r["split"] for r in rep["results"]} == {"held_out"} and rep["n_held_out_episodes"] >= 1
    assert labels[-1].startswith("retrained") and len(labels) == 3
    assert FastTokenizer.load(tmp_path / "rt").sha256 != FastTokenizer.load("fast-plus").sha256


def test_re_horizon_without_data_needs_fps_for_seconds(run_cli, tmp_path):
    code, _, err = run_cli("re-horizon", "fast-plus", "--horizon", "400ms", "-o", tmp_path / "x")
    assert code == 2 and one_line_error(err) and "--fps" in err
    code, _, err = run_cli("re-horizon", "fast-plus", "--horizon", "400ms", "--fps", "15", "--action-dim", "8", "-o", tmp_path / "x")
    assert code == 0 and FastTokenizer.load(tmp_path / "x").time_horizon == 6


def test_info_and_inspect(run_cli):
    code, out, _ = run_cli("info", "fast-plus", "--json")
    info = json.loads(out)
    assert info["format"] == 1 and info["horizon_steps"] is None
    assert info["sha256"].startswith("6507dd70") and info["vocab_size"] == 2048 and info["dead_ids"] == []
    assert sum(info["C_v_histogram"].values()) == 2048
    code, out, _ = run_cli("info", "fast-plus", "--horizon-steps", "6", "--json")
    assert json.loads(out)["coef_range"] == [-24, 24]
    code, out, _ = run_cli("inspect", "fast-plus", "0", "300", "--json")
    rows = json.loads(out)["results"]
    assert rows[0]["coefficients"] == [33 - 354] and rows[1]["C_v"] == 1
    code, _, err = run_cli("inspect", "fast-plus", "99999")
    assert code == 2 and one_line_error(err)


def test_bad_tokenizer_dirs(run_cli, tmp_path):
    code, _, err = run_cli("info", tmp_path / "nope")
    assert code == 2 and one_line_error(err)
    d = tmp_path / "broken"
    d.mkdir()
    (d / "tokenizer.json").write_text("{}")
    (d / "processor_config.json").write_text(json.dumps({"scale": 10, "min_token": 0}))
    code, _, err = run_cli("info", d)
    assert code == 2 and one_line_error(err) and "tokenizer.json" in err


def test_stats_json_keys_and_several_horizons(run_cli, tmp_path):
    code, out, err = run_cli("stats", LEROBOT_V3, "--horizon", "100ms", "--json")
    assert code == 0, err
    r = one_result(out)
    for key in ("fps", "horizon_steps", "action_dim", "n_episodes", "n_chunks", "token_length", "suggested_B",
                "histogram", "mse", "mse_per_dim", "max_abs_error", "compression_ratio", "decode_failures", "clipped"):
        assert key in r
    assert (r["fps"], r["horizon_steps"], r["action_dim"], r["n_episodes"]) == (80, 8, 4, 30)
    assert set(r["suggested_B"]) == {"0.95", "0.99", "1.0"}
    assert r["suggested_B"]["0.99"] == r["token_length"]["p99"]
    assert sum(r["histogram"].values()) == r["n_chunks"] == 1663 - 30 * 7
    code, out, _ = run_cli("stats", LEROBOT_V3, SAMPLES / "metaworld-demo.npz", "--horizon", "100ms,200ms", "--json",
                           "--plot", tmp_path / "h.png")
    res = json.loads(out)["results"]
    assert len(res) == 4 and {x["horizon"] for x in res} == {"100ms", "200ms"}
    assert (tmp_path / "h.png").read_bytes()[:4] == b"\x89PNG"


def test_stats_dataset_norm_stats_differ_from_exact(run_cli):
    exact = one_result(run_cli("stats", LEROBOT_V3, "--horizon", "8steps", "--json")[1])
    dataset = one_result(run_cli("stats", LEROBOT_V3, "--horizon", "8steps", "--norm-stats", "dataset", "--json")[1])
    assert dataset["clipped"]["normalization"] > exact["clipped"]["normalization"]


def test_stats_horizon_not_whole_steps(run_cli):
    code, _, err = run_cli("stats", LEROBOT_V3, "--horizon", "33ms")
    assert code == 2 and one_line_error(err) and "steps" in err


def test_stats_counts_and_drops_nan_chunks(run_cli, tmp_path):
    rng = np.random.default_rng(0)
    a = np.cumsum(rng.normal(0, 0.1, (100, 3)), axis=0)
    a[10, 1] = np.nan
    path = tmp_path / "nan.npz"
    np.savez(path, episode_0=a, fps=np.array(10.0))
    code, out, err = run_cli("stats", path, "--horizon", "4steps", "--json")
    assert code == 0, err
    r = one_result(out)
    assert r["nonfinite_chunks_dropped"] == 4  # the windows starting at steps 7, 8, 9 and 10
    assert r["n_chunks"] == 97 - 4 and r["decode_failures"] == 0
    code, _, err = run_cli("stats", path, "--horizon", "4steps", "--strict")
    assert code == 2 and one_line_error(err)


def test_train_on_a_single_episode_warns_and_skips_validation(run_cli, tmp_path):
    path = tmp_path / "one.npy"
    np.save(path, np.cumsum(np.random.default_rng(0).normal(0, 0.1, (300, 3)), axis=0))
    code, out, err = run_cli("train", path, "--horizon", "8", "--fps", "10", "--vocab-size", "300", "-o", tmp_path / "t", "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert "nothing to hold out" in err and [r["split"] for r in doc["results"]] == ["train"]
    assert doc["n_held_out_episodes"] == 0


@pytest.mark.parametrize("args,needle", [
    (["--vocab-size", "100"], "vocab-size"),
    (["--scale", "0"], "scale"),
    (["--val-episodes", "1.5"], "val-episodes"),
    (["--code-start", "middle"], "code-start"),
])
def test_train_validates_options_before_reading(run_cli, tmp_path, args, needle):
    code, _, err = run_cli("train", tmp_path / "never-read.npz", "-o", tmp_path / "t", *args)
    assert code == 2 and one_line_error(err) and needle in err


@pytest.mark.parametrize("argv,needle", [
    (["stats", "x.npz", "--horizon", "8", "--nope"], "No such option"),
    (["nosuch"], "No such command"),
    (["build-dp", "--B", "20"], "Missing option"),
    (["inspect", "fast-plus", "abc"], "Invalid value"),
])
def test_usage_errors_exit_2_with_one_line(run_cli, argv, needle):
    code, _, err = run_cli(*argv)
    assert code == 2 and one_line_error(err) and needle in err


def test_stats_keeps_horizons_that_have_chunks(run_cli):
    code, out, err = run_cli("stats", SAMPLES / "lerobot" / "push-v3", "--horizon", "200ms,400ms,1s", "--json")
    assert code == 0, err
    res = json.loads(out)["results"]
    assert [r["horizon"] for r in res] == ["200ms", "400ms", "1s"] and "1s: no full chunk" in err
    assert res[2]["n_chunks"] == 0 and res[2]["mse"] is None and res[2]["suggested_B"]["0.99"] is None
    code, _, err = run_cli("stats", SAMPLES / "lerobot" / "push-v3", "--horizon", "5s")
    assert code == 2 and one_line_error(err)


def test_stats_numbers_match_an_independent_computation(run_cli, tmp_path):
    """Chunks, lengths, percentiles, MSE, compression and clipping recomputed with numpy + the reference tokenizer."""
    from scipy.fft import dct, idct
    from transformers import PreTrainedTokenizerFast

    rng = np.random.default_rng(4)
    eps = [np.cumsum(rng.normal(0, 0.05, (int(rng.integers(20, 90)), 3)), axis=0) for _ in range(12)]
    path = tmp_path / "e.npz"
    np.savez(path, **{f"episode_{i}": e for i, e in enumerate(eps)}, fps=np.array(10.0))
    h, stride = 6, 2
    code, out, err = run_cli("stats", path, "--horizon", f"{h}steps", "--stride", str(stride), "--json")
    assert code == 0, err
    r = one_result(out)
    allv = np.concatenate(eps)
    q01, q99 = np.quantile(allv, [0.01, 0.99], axis=0)
    raw = [2 * (e - q01) / (q99 - q01 + 1e-6) - 1 for e in eps]
    clipped = sum(int(((x < -1) | (x > 1)).sum()) for x in raw if len(x) >= h)
    chunks = np.array([np.clip(x, -1, 1)[s:s + h] for x in raw for s in range(0, len(x) - h + 1, stride)])
    ref = PreTrainedTokenizerFast(tokenizer_file=str(FastTokenizer.load("fast-plus").path / "tokenizer.json"))
    coef = np.around(dct(chunks, axis=1, norm="ortho") * 10)
    lengths = np.array([len(ref("".join(map(chr, (c.flatten() + 354).astype(int))))["input_ids"]) for c in coef])
    recon = idct(coef / 10, axis=1, norm="ortho")
    assert r["n_chunks"] == len(chunks) and r["clipped"]["normalization"] == clipped
    assert r["token_length"]["mean"] == pytest.approx(lengths.mean())
    assert r["token_length"]["max"] == lengths.max() and r["token_length"]["min"] == lengths.min()
    for q, key in ((0.5, "p50"), (0.9, "p90"), (0.99, "p99")):
        assert r["token_length"][key] == int(np.quantile(lengths, q, method="inverted_cdf"))
    assert r["suggested_B"]["0.95"] == int(np.quantile(lengths, 0.95, method="inverted_cdf"))
    assert r["mse"] == pytest.approx(((recon - chunks) ** 2).mean(), rel=1e-9)
    np.testing.assert_allclose(r["mse_per_dim"], ((recon - chunks) ** 2).mean(axis=(0, 1)), rtol=1e-9)
    assert r["compression_ratio"] == pytest.approx(h * 3 / lengths.mean())
    assert r["max_abs_error"] == pytest.approx(np.abs(recon - chunks).max())


def test_quiet_and_verbose_flags_work_after_the_subcommand(run_cli):
    code, out, err = run_cli("stats", LEROBOT_V3, "--horizon", "8steps", "--json", "-q")
    assert code == 0 and one_result(out)["n_chunks"] > 0 and "source:" not in err


def test_stats_robot_units_mse(run_cli):
    code, out, err = run_cli("stats", LEROBOT_V3, "--horizon", "8steps", "--robot-units", "--json")
    assert code == 0, err
    r = one_result(out)
    robot = np.array(r["mse_robot_units"])
    # the quantile map is affine per dim: robot-unit MSE = normalized MSE × ((q99 − q01 + 1e-6) / 2)²
    from fasttok.normalize import compute_norm_stats
    from fasttok.readers import open_source

    st = compute_norm_stats(open_source(LEROBOT_V3))
    scale2 = ((st.q99 - st.q01 + 1e-6) / 2) ** 2
    nonconst = st.q99 > st.q01
    np.testing.assert_allclose(robot[nonconst], np.array(r["mse_per_dim"])[nonconst] * scale2[nonconst], rtol=1e-6)


def test_stats_warns_when_normalization_clips_a_lot_and_records_the_source(run_cli):
    code, out, err = run_cli("stats", LEROBOT_V3, "--horizon", "8steps", "--norm-stats", "dataset", "--json")
    r = one_result(out)
    assert code == 0 and "clipped 22" in err and 0.2 < r["clipped"]["normalization_share"] < 0.25
    code, out, err = run_cli("stats", LEROBOT_V3, "--horizon", "8steps", "--json")
    assert "clipped" not in err and one_result(out)["clipped"]["normalization_share"] < 0.03
    code, out, _ = run_cli("stats", SAMPLES / "mcap-ros2" / "push-v3.mcap", "--horizon", "8steps", "--json")
    info = one_result(out)["source_info"]
    assert info["topic"] == "/robot/cmd" and info["rate"]["count_rate_hz"] == pytest.approx(80, rel=0.01)
