"""``fasttok build-dp`` end to end through ``fasttok_cli.app.main``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from constraints_helpers import trained_tokenizer

from fasttok.constraints import ConstraintTables
from fasttok.constraints.latency import LatencyProfile
from fasttok.testing.data import scaled_sine_episodes
from fasttok_cli.app import main


def _npz(path, n=12, length=80, d=4, seed=0, fps=15.0):
    rng = np.random.default_rng(seed)
    eps = scaled_sine_episodes(rng, n, length, d, noise=0.02)
    np.savez(path, fps=np.float64(fps), **{f"episode_{i}": e for i, e in enumerate(eps)})
    return path


def test_fixed_B_writes_both_modes(tmp_path, capsys):
    out = tmp_path / "dp"
    rc = main(["build-dp", "--B", "20", "--steps", "6", "--action-dim", "8", "-o", str(out), "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["B"] == 20 and res["C"] == 48 and res["mode"] == "exact"
    assert res["format"] == 1 and res["output"] == str(out) and (res["horizon"], res["horizon_steps"]) == ("6steps", 6)
    with np.load(out / "constraints.npz") as z:
        assert z["C_v"].dtype == np.int32 and z["C_v"].shape == (2048,)
        assert z["T_DP"].dtype == bool and z["T_DP"].shape == (21, 49)
        assert "auto_next" in z.files and "auto_finish" in z.files
    man = json.loads((out / "manifest.json").read_text())
    assert man["coef_range"] == [-24, 24] and man["horizon_steps"] == 6 and man["action_dim"] == 8
    assert ConstraintTables.load(out).mode == "exact"
    assert ConstraintTables.load(out, mode="capacity").mode == "capacity"


def test_horizon_in_ms_equals_steps(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["build-dp", "--B", "20", "--horizon", "400ms", "--fps", "15", "--action-dim", "8", "-o", str(a)]) == 0
    assert main(["build-dp", "--B", "20", "--horizon", "6steps", "--action-dim", "8", "-o", str(b)]) == 0
    ta, tb = ConstraintTables.load(a), ConstraintTables.load(b)
    assert ta.C == tb.C == 48
    np.testing.assert_array_equal(ta.finish, tb.finish)


def test_infeasible_B_is_one_line_exit_2(tmp_path, capsys):
    rc = main(["build-dp", "--B", "1", "--steps", "6", "--action-dim", "8", "-o", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert "infeasible" in err and "smallest feasible B is" in err
    assert not (tmp_path / "x").exists()


def test_exactly_one_B_source(tmp_path, capsys):
    assert main(["build-dp", "--steps", "6", "--action-dim", "8", "-o", str(tmp_path / "x")]) == 2
    assert "exactly one of --B" in capsys.readouterr().err
    assert main(["build-dp", "--B", "3", "--auto-B", "0.9", "--steps", "6", "--action-dim", "8", "-o", str(tmp_path / "x")]) == 2
    assert main(["build-dp", "--auto-B", "0.9", "--steps", "6", "--action-dim", "8", "-o", str(tmp_path / "x")]) == 2
    assert "--coverage" in capsys.readouterr().err


def test_hash_mismatch_refused(tmp_path, capsys):
    tok = trained_tokenizer(100, 1)
    tdir = tok.save(tmp_path / "tok")
    out = tmp_path / "dp"
    assert main(["build-dp", "--B", "12", "--tokenizer", str(tdir), "--steps", "4", "--action-dim", "3", "-o", str(out)]) == 0
    loaded = ConstraintTables.load(out, tokenizer=tok)
    assert loaded.tokenizer_sha256 == tok.sha256
    from fasttok.errors import ArtifactError
    from fasttok.tokenizer import FastTokenizer

    with pytest.raises(ArtifactError, match="tokenizer sha256"):
        ConstraintTables.load(out, tokenizer=FastTokenizer.load("fast-plus"))


def test_auto_B_with_coverage(tmp_path, capsys):
    src = _npz(tmp_path / "demo.npz")
    out = tmp_path / "dp"
    rc = main(["build-dp", "--auto-B", "0.99", "--coverage", str(src), "--steps", "6", "-o", str(out), "--json"])
    assert rc == 0, capsys.readouterr().err
    res = json.loads(capsys.readouterr().out)
    cov = res["coverage"]
    assert res["action_dim"] == 4  # from the source: FAST+ has no action_dim of its own
    assert cov["n_chunks"] == 12 * (80 - 6 + 1)
    assert cov["share_within_B"] >= 0.99 and cov["B"] == res["B"] == cov["suggested_B"]["0.99"]
    assert cov["capacity_mismatches"] == 0 and cov["not_admitted"] == 0
    # B − 1 would not reach 99 %
    man = json.loads((out / "manifest.json").read_text())
    assert man["coverage"]["share_within_B"] >= 0.99 and man["B_source"].startswith("--auto-B")


def test_latency_profile_chain_and_low_coverage_warning(tmp_path, capsys):
    src = _npz(tmp_path / "demo.npz")
    prof = tmp_path / "lat.json"
    LatencyProfile({L: 200.0 + 25.0 * L for L in range(1, 30)}, device="test").save(prof)
    out = tmp_path / "dp"
    args = ["build-dp", "--latency-profile", str(prof), "--control-period", "66.7ms", "--external-latency", "9ms",
            "--steps", "6", "--action-dim", "4", "-o", str(out)]
    assert main(args) == 0
    text = capsys.readouterr().out
    # deadline 6·66.7 = 400.2 ms; 200 + 25·B + 9 < 400.2 → B = 7 (384 ms), B = 8 gives 409 ms
    assert "B = 7: worst latency 375 ms" in text and "B = 8 would not be in time" in text
    assert ConstraintTables.load(out).B == 7
    # with coverage, a latency-chosen B below the 99 % mark is warned about
    assert main(args + ["--coverage", str(src)]) == 0
    cap = capsys.readouterr()
    assert "covers only" in cap.err
    # the period defaults to 1/fps
    assert main(["build-dp", "--latency-profile", str(prof), "--fps", "15", "--steps", "6", "--action-dim", "4",
                 "-o", str(out), "--json"]) == 0
    # no ε: 200 + 25·8 = 400 ms = exactly 6 periods of 1/15 s: on the deadline is late → B = 7
    assert json.loads(capsys.readouterr().out)["B"] == 7
    assert main(["build-dp", "--latency-profile", str(prof), "--steps", "6", "--action-dim", "4", "-o", str(out)]) == 2
    assert "control period" in capsys.readouterr().err


def test_help_documents_the_strict_deadline(capsys):
    assert main(["build-dp", "--help"]) == 0
    text = capsys.readouterr().out
    assert "delta_B + eps < m * dt" in text and "(strictly)" in text and "t+m or later" in text


def test_tables_refuse_a_tokenizer_whose_config_changed(tmp_path):
    """Same tokenizer.json (same sha256) but another max_token: the exact guarantee would break."""
    import json
    import shutil

    from fasttok.constraints import ConstraintTables, build_tables
    from fasttok.errors import ArtifactError
    from fasttok.tokenizer import FastTokenizer

    rng = np.random.default_rng(0)
    tok = FastTokenizer.fit(np.clip(np.cumsum(rng.normal(0, 0.2, (800, 6, 2)), axis=1), -1, 1), vocab_size=300)
    src = tok.save(tmp_path / "tok")
    build_tables(tok, B=20, horizon_steps=6, action_dim=2).save(tmp_path / "dp")
    ConstraintTables.load(tmp_path / "dp", tokenizer=FastTokenizer.load(src))  # the right one loads
    shutil.copytree(src, tmp_path / "tok2")
    cfg = json.loads((tmp_path / "tok2" / "processor_config.json").read_text())
    cfg["max_token"] = cfg["max_token"] - 3
    (tmp_path / "tok2" / "processor_config.json").write_text(json.dumps(cfg))
    other = FastTokenizer.load(tmp_path / "tok2")
    assert other.sha256 == tok.sha256
    with pytest.raises(ArtifactError, match="coef_range"):
        ConstraintTables.load(tmp_path / "dp", tokenizer=other)
    with pytest.raises(ArtifactError, match="coef_range"):
        ConstraintTables.load(tmp_path / "dp").check_tokenizer(other)


def test_build_dp_warns_when_the_source_rate_differs_from_the_tokenizers(tmp_path, capsys):
    from pathlib import Path

    samples = Path(__file__).parents[2] / "datasets" / "samples"
    assert main(["re-horizon", "fast-plus", "--horizon", "400ms", "--fps", "15", "--action-dim", "4",
                 "-o", str(tmp_path / "fp400")]) == 0
    capsys.readouterr()
    code = main(["build-dp", "--tokenizer", str(tmp_path / "fp400"), "--auto-B", "0.99", "--coverage",
                 str(samples / "npz" / "push-v3.npz"), "-o", str(tmp_path / "dp")])
    err = capsys.readouterr().err
    assert code == 0 and "set at 15 Hz (400 ms)" in err and "80 Hz" in err


def test_coverage_agrees_with_stats_and_never_stitches_across_nan_rows():
    from fasttok.constraints.coverage import token_lengths
    from fasttok.normalize import compute_norm_stats
    from fasttok.stats import token_stats
    from fasttok.tokenizer import FastTokenizer

    rng = np.random.default_rng(2)
    eps = [np.cumsum(rng.normal(0, 0.1, (60, 3)), axis=0) for _ in range(5)]
    eps[2][30, 1] = np.nan  # one bad row: the 6 windows over it must go, nothing else
    tok = FastTokenizer.load("fast-plus")
    norm = compute_norm_stats(eps)
    rep = token_lengths(tok, eps, 6, norm_stats=norm)
    st = token_stats(tok, eps, 6, norm=norm)
    assert rep.n_chunks == st.n_chunks == 5 * 55 - 6
    assert rep.nonfinite_chunks_dropped == st.nonfinite_chunks_dropped == 6
    assert rep.smallest_B(0.99) == st.suggested_B["0.99"] and rep.smallest_B(1.0) == st.suggested_B["1.0"]


def test_tables_refuse_a_re_horizoned_copy_with_another_shape(tmp_path, capsys):
    from fasttok.constraints import ConstraintTables, build_tables
    from fasttok.errors import ArtifactError
    from fasttok.tokenizer import FastTokenizer

    fp = FastTokenizer.load("fast-plus")
    build_tables(fp, B=40, horizon_steps=32, action_dim=4).save(tmp_path / "dp")
    assert main(["re-horizon", "fast-plus", "--horizon", "6", "--action-dim", "8", "-o", str(tmp_path / "t68")]) == 0
    t68 = FastTokenizer.load(tmp_path / "t68")
    assert t68.sha256 == fp.sha256  # same merges, so the hash alone cannot tell them apart
    with pytest.raises(ArtifactError, match="time_horizon = None"):
        ConstraintTables.load(tmp_path / "dp", tokenizer=t68)
    ConstraintTables.load(tmp_path / "dp", tokenizer=fp)  # FAST+ itself has no configured shape
