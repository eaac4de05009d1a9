"""Norm stats files: openpi's and LeRobot's read by content, openpi's written by train, and every bad file,
mismatched dimension or disagreeing --action-dim refused with one line (exit 2) before any work."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import LEROBOT_V3

from fasttok.errors import ArtifactError
from fasttok.normfiles import detect_format, read_norm_stats_file
from fasttok.readers import open_source
from fasttok.tokenizer import FastTokenizer

SAMPLES = Path(__file__).parents[2] / "datasets" / "samples"
FIXTURE_STATS = LEROBOT_V3 / "meta" / "stats.json"


def one_line_error(err: str) -> bool:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    return len(lines) >= 1 and lines[-1].startswith("fasttok: error:") and "Traceback" not in err \
        and sum(ln.startswith("fasttok: error:") for ln in lines) == 1


def results(stdout: str) -> list[dict]:
    obj = json.loads(stdout)
    return obj["results"] if "results" in obj else [obj]


def _write(path: Path, obj) -> Path:
    path.write_text(json.dumps(obj))
    return path


OPENPI = {"norm_stats": {
    "actions": {"mean": [0.1, 0.2, 0.3, 0.5], "std": [1.0, 1.1, 1.2, 0.5],
                "q01": [-1.5, -0.1, -1.7, 0.0], "q99": [0.8, 2.4, 2.1, 1.0]},
    "state": {"mean": [0.0, 0.0], "std": [1.0, 1.0], "q01": [-3.0, -2.0], "q99": [3.0, 2.0]},
}}


def test_openpi_file_is_read_by_content(tmp_path):
    path = _write(tmp_path / "norm_stats.json", OPENPI)
    assert detect_format(json.loads(path.read_text())) == "openpi"
    st = read_norm_stats_file(path)  # default key action -> openpi's "actions"
    assert st.dim == 4 and st.mode == "quantile" and st.min is None and st.max is None
    np.testing.assert_array_equal(st.q01, OPENPI["norm_stats"]["actions"]["q01"])
    np.testing.assert_array_equal(st.std, OPENPI["norm_stats"]["actions"]["std"])
    assert "actions" in st.origin and str(path) in st.origin
    assert read_norm_stats_file(path, keys=("state",)).q99.tolist() == [3.0, 2.0]
    assert read_norm_stats_file(path, dims=(0, 3)).q99.tolist() == [0.8, 1.0]
    with pytest.raises(ArtifactError, match="no entry for --key velocity"):
        read_norm_stats_file(path, keys=("velocity",))
    with pytest.raises(ArtifactError, match="--dims selects dimension 9"):
        read_norm_stats_file(path, dims=(9,))
    no_q = {"norm_stats": {"actions": {"mean": [0.0], "std": [1.0], "q01": None, "q99": None}}}
    with pytest.raises(ArtifactError, match=r"lacks \['q01', 'q99'\]"):
        read_norm_stats_file(_write(tmp_path / "noq.json", no_q))
    bad = json.loads(json.dumps(OPENPI))
    bad["norm_stats"]["actions"]["q99"][2] = -2.0
    with pytest.raises(ArtifactError) as err:
        read_norm_stats_file(_write(tmp_path / "bad.json", bad))
    assert "q99 < q01 on dimension 2" in str(err.value) and str(tmp_path / "bad.json") in str(err.value)


def test_lerobot_stats_file_hand_written_and_the_fixture(tmp_path):
    hand = {"action": {"min": [-1.0, 0.0], "max": [1.0, 2.0], "mean": [0.0, 1.0], "std": [0.5, 0.5],
                       "q01": [-0.9, 0.1], "q99": [0.9, 1.9], "q50": [0.0, 1.0], "count": [100]},
            "observation.state": {"min": [0.0], "max": [1.0], "mean": [0.5], "std": [0.1], "q01": [0.1],
                                  "q99": [0.9], "count": [100]}}
    path = _write(tmp_path / "stats.json", hand)
    assert detect_format(hand) == "lerobot"
    st = read_norm_stats_file(path)
    assert st.q99.tolist() == [0.9, 1.9] and st.max.tolist() == [1.0, 2.0] and st.count == 100
    both = read_norm_stats_file(path, keys=("action", "observation.state"), dims=(1, 2))
    assert both.q01.tolist() == [0.1, 0.1]
    with pytest.raises(ArtifactError, match="has no feature 'actions'"):
        read_norm_stats_file(path, keys=("actions",))
    v21 = {"action": {k: v for k, v in hand["action"].items() if k not in ("q01", "q99")}}
    with pytest.raises(ArtifactError, match="lacks"):
        read_norm_stats_file(_write(tmp_path / "v21.json", v21))

    # the bundled fixture's meta/stats.json reads exactly as the dataset reader's lerobot_stats
    from fasttok.normalize import NormStats

    fixture = read_norm_stats_file(FIXTURE_STATS)
    via_reader = NormStats.from_lerobot_stats(open_source(LEROBOT_V3).source_stats.stats)
    for k in ("q01", "q99", "mean", "std", "min", "max"):
        np.testing.assert_array_equal(getattr(fixture, k), getattr(via_reader, k))
    assert fixture.dim == 4 and fixture.count == 1663


def test_unknown_json_is_refused(tmp_path):
    with pytest.raises(ArtifactError, match="not a norm stats file"):
        read_norm_stats_file(_write(tmp_path / "x.json", {"hello": 1}))


def test_stats_cli_reads_lerobot_file_like_the_dataset_keyword(run_cli):
    a = results(run_cli("stats", LEROBOT_V3, "--horizon", "8steps", "--norm-stats", "dataset", "--json")[1])[0]
    code, out, err = run_cli("stats", LEROBOT_V3, "--horizon", "8steps", "--norm-stats", FIXTURE_STATS, "--json")
    assert code == 0, err
    b = results(out)[0]
    assert a["mse"] == b["mse"] and a["histogram"] == b["histogram"] and a["clipped"] == b["clipped"]
    # a directory holding meta/stats.json (or openpi's norm_stats.json) names its file
    c = results(run_cli("stats", LEROBOT_V3, "--horizon", "8steps", "--norm-stats", LEROBOT_V3, "--json")[1])[0]
    assert c["mse"] == a["mse"] and str(FIXTURE_STATS) in c["normalization"]


def test_train_exports_openpi_norm_stats_and_they_round_trip(run_cli, episodes_npz, tmp_path):
    path, _ = episodes_npz
    out = tmp_path / "tok"
    code, _, err = run_cli("train", path, "--horizon", "100ms", "--vocab-size", "300", "-o", out,
                           "--export-norm-stats", "openpi")
    assert code == 0, err
    doc = json.loads((out / "norm_stats.json").read_text())
    assert doc["kind"] == "fasttok-norm-stats" and set(doc["norm_stats"]) == {"actions"}
    entry = doc["norm_stats"]["actions"]
    assert set(entry) == {"mean", "std", "q01", "q99"}
    for k in entry:
        assert entry[k] == doc[k] and len(entry[k]) == 7
    tok = FastTokenizer.load(out)
    assert tok.norm_stats.export_openpi
    # openpi's part alone (what openpi's loader keeps) imports back to the same numbers
    pure = _write(tmp_path / "openpi_norm_stats.json", {"norm_stats": doc["norm_stats"]})
    back = read_norm_stats_file(pure)
    for k in ("mean", "std", "q01", "q99"):
        np.testing.assert_array_equal(getattr(back, k), getattr(tok.norm_stats, k))
    # and gives the same statistics as the tokenizer's own file
    a = results(run_cli("stats", path, "--horizon", "100ms", "-t", out, "--json")[1])[0]
    b = results(run_cli("stats", path, "--horizon", "100ms", "-t", out, "--norm-stats", pure, "--json")[1])[0]
    assert a["mse"] == b["mse"] and a["histogram"] == b["histogram"]
    openpi_assets = tmp_path / "assets"
    openpi_assets.mkdir()
    shutil.copy(pure, openpi_assets / "norm_stats.json")
    c = results(run_cli("stats", path, "--horizon", "100ms", "-t", out, "--norm-stats", openpi_assets, "--json")[1])[0]
    assert c["mse"] == a["mse"]
    # a re-horizoned copy keeps the openpi block
    assert run_cli("re-horizon", out, "--horizon", "4steps", "-o", tmp_path / "short")[0] == 0
    assert json.loads((tmp_path / "short" / "norm_stats.json").read_text())["norm_stats"] == doc["norm_stats"]
    # without the option there is no openpi block
    assert run_cli("train", path, "--horizon", "100ms", "--vocab-size", "300", "-o", tmp_path / "plain")[0] == 0
    assert "norm_stats" not in json.loads((tmp_path / "plain" / "norm_stats.json").read_text())
    code, _, err = run_cli("train", path, "--horizon", "100ms", "-o", tmp_path / "x", "--export-norm-stats", "tf")
    assert code == 2 and one_line_error(err) and not (tmp_path / "x").exists()


@pytest.mark.parametrize("change, needles", [
    (lambda d: d["q99"].__setitem__(1, d["q01"][1] - 1.0), ["q99 < q01", "dimension 1"]),
    (lambda d: d["q01"].__setitem__(3, float("nan")), ["q01 is nan", "dimension 3"]),
    (lambda d: d["mean"].__setitem__(0, float("inf")), ["mean is inf", "dimension 0"]),
    (lambda d: [d[k].pop() for k in ("q01", "q99", "mean", "std", "min", "max")], ["3 dimension(s)", "has 4"]),
])
def test_stats_cli_refuses_bad_norm_stats_files(run_cli, tmp_path, change, needles):
    from fasttok.normalize import compute_norm_stats

    d = compute_norm_stats(open_source(LEROBOT_V3)).to_dict()
    change(d)
    path = tmp_path / "norm_stats.json"
    path.write_text(json.dumps(d))  # NaN/inf as JSON's NaN/Infinity, as Python writes them
    code, out, err = run_cli("stats", LEROBOT_V3, "--horizon", "8steps", "--norm-stats", path, "--json")
    assert code == 2 and one_line_error(err) and out == "", err
    assert str(path) in err and all(n in err for n in needles), err


def test_tokenizer_with_bad_or_mismatched_norm_stats(run_cli, tmp_path):
    tok_dir = tmp_path / "t"
    code, _, err = run_cli("re-horizon", "fast-plus", "--horizon", "8steps", "--on", LEROBOT_V3, "-o", tok_dir)
    assert code == 0, err
    ns = json.loads((tok_dir / "norm_stats.json").read_text())
    # a source of another dimension: refused before any work, naming the tokenizer's file
    code, out, err = run_cli("stats", SAMPLES / "npz" / "push-v3.npz", "--horizon", "8steps", "-t", tok_dir,
                             "--dims", "0:3")
    assert code == 2 and one_line_error(err) and str(tok_dir / "norm_stats.json") in err and "has 3" in err
    # a broken file inside the tokenizer directory
    ns["q99"][0] = ns["q01"][0] - 1
    (tok_dir / "norm_stats.json").write_text(json.dumps(ns))
    code, _, err = run_cli("stats", LEROBOT_V3, "--horizon", "8steps", "-t", tok_dir)
    assert code == 2 and one_line_error(err) and "q99 < q01 on dimension 0" in err
    # a config whose action_dim disagrees with its norm stats
    ns["q99"][0] = ns["q01"][0] + 1
    (tok_dir / "norm_stats.json").write_text(json.dumps(ns))
    cfg = json.loads((tok_dir / "processor_config.json").read_text())
    cfg["action_dim"] = 8
    (tok_dir / "processor_config.json").write_text(json.dumps(cfg))
    code, _, err = run_cli("info", tok_dir)
    assert code == 2 and one_line_error(err) and "action_dim 8" in err and "4 dimension(s)" in err


def test_re_horizon_refuses_an_action_dim_that_disagrees(run_cli, tmp_path):
    out = tmp_path / "out"
    code, _, err = run_cli("re-horizon", "fast-plus", "--horizon", "400ms", "--on", SAMPLES / "metaworld-demo.npz",
                           "--action-dim", "8", "-o", out)
    assert code == 2 and one_line_error(err) and "--action-dim 8" in err and "4 dimension(s)" in err
    assert not out.exists()
    # a tokenizer with 4-dim norm stats cannot be re-horizoned to 8 dims (config and norm stats would differ)
    tok_dir = tmp_path / "t4"
    assert run_cli("re-horizon", "fast-plus", "--horizon", "8steps", "--on", LEROBOT_V3, "-o", tok_dir)[0] == 0
    code, _, err = run_cli("re-horizon", tok_dir, "--horizon", "4steps", "--action-dim", "8", "-o", out)
    assert code == 2 and one_line_error(err) and "norm stats" in err and not out.exists()
    code, _, err = run_cli("re-horizon", tok_dir, "--horizon", "4steps", "--on", SAMPLES / "npz" / "push-v3.npz",
                           "--dims", "0:3", "-o", out)
    assert code == 2 and one_line_error(err) and "norm stats" in err and not out.exists()
    code, _, err = run_cli("re-horizon", "fast-plus", "--horizon", "4steps", "--action-dim", "0", "-o", out)
    assert code == 2 and one_line_error(err) and not out.exists()
    # agreeing values still work
    code, _, err = run_cli("re-horizon", tok_dir, "--horizon", "4steps", "--action-dim", "4", "-o", out)
    assert code == 0, err
    t = FastTokenizer.load(out)
    assert t.action_dim == 4 == t.norm_stats.dim


def test_the_names_that_moved_out_of_normstats_still_resolve_there():
    """normstats was split (files: normfiles, the resolver: normchoice); the old import paths still work."""
    from fasttok import normchoice, normfiles, normstats

    for name, module in (("detect_format", normfiles), ("read_norm_stats_file", normfiles),
                         ("FILE_FORMATS", normfiles), ("resolve_norm_stats", normchoice),
                         ("norm_stats_from_spec", normchoice), ("check_norm_spec", normchoice),
                         ("NormChoice", normchoice), ("NORM_KEYWORDS", normchoice)):
        assert getattr(normstats, name) is getattr(module, name)
    with pytest.raises(AttributeError):
        normstats.no_such_name  # noqa: B018
