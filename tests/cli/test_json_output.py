"""Every --json document: one object, ``format`` first, shared field names (docs/json.md)."""

from __future__ import annotations

import json
from pathlib import Path

from conftest import LEROBOT_V3

DOCS = Path(__file__).parents[2] / "docs" / "json.md"


def _doc(run_cli, *args) -> dict:
    code, out, err = run_cli(*args, "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert isinstance(doc, dict) and next(iter(doc)) == "format" and doc["format"] == 1
    return doc


def test_every_json_command_carries_the_format_and_shared_names(run_cli, tmp_path):
    one = _doc(run_cli, "stats", LEROBOT_V3, "--horizon", "8steps")
    assert set(one) == {"format", "results"} and len(one["results"]) == 1  # a list even for one result
    assert one["results"][0]["label"] and one["results"][0]["horizon"] == "8steps"
    rh = _doc(run_cli, "re-horizon", "fast-plus", "--horizon", "6", "--action-dim", "3", "-o", tmp_path / "rh")
    assert rh["results"] == [] and rh["output"] == str(tmp_path / "rh")
    assert (rh["horizon"], rh["horizon_steps"]) == ("6", 6) and rh["source_tokenizer"] == "fast-plus"
    dp = _doc(run_cli, "build-dp", "--B", "20", "--horizon", "6steps", "--action-dim", "3", "-o", tmp_path / "dp")
    assert dp["output"] == str(tmp_path / "dp") and (dp["horizon"], dp["horizon_steps"]) == ("6steps", 6)
    info = _doc(run_cli, "info", tmp_path / "rh")
    assert info["horizon_steps"] == 6 and "results" not in info
    ins = _doc(run_cli, "inspect", "fast-plus", "0", "1")
    assert [r["id"] for r in ins["results"]] == [0, 1]
    conv = _doc(run_cli, "convert", LEROBOT_V3, "-o", tmp_path / "x.npz")
    assert conv["output"] == str(tmp_path / "x.npz")


def test_the_json_fields_are_documented():
    text = DOCS.read_text()
    for name in ("output", "tokenizer_sha256", "horizon_steps", "held_out", "n_held_out_episodes", "split",
                 "results", "source_tokenizer_sha256"):
        assert f"`{name}`" in text or f'"{name}"' in text, name
    assert "docs/json.md" in (DOCS.parents[1] / "README.md").read_text()
