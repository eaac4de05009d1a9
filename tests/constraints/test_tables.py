"""Tables never truncate: full width off a terminal, folded cells on a narrow one; per-dim MSE rows."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from conftest import LEROBOT_V3

from fasttok_cli.common import fmt_float


def _fasttok(*args: str, columns: int = 20) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": str(columns), "NO_COLOR": "1"}
    return subprocess.run([sys.executable, "-m", "fasttok_cli.app", *map(str, args)], env=env,
                          capture_output=True, text=True, timeout=120)


def test_a_piped_table_keeps_every_number_and_the_per_dim_rows():
    args = ("stats", LEROBOT_V3, "--horizon", "8steps", "--robot-units")
    table = _fasttok(*args)
    assert table.returncode == 0, table.stderr
    result = json.loads(_fasttok(*args, "--json").stdout)["results"][0]
    text = table.stdout
    assert "…" not in text
    assert f"{result['label']}" in text and "quantile q01/q99 computed exactly from the source" in text
    lines = text.splitlines()
    for i, name in enumerate(result["dim_names"]):
        normalized = next(ln for ln in lines if f"MSE {i} {name} " in ln and "robot units" not in ln)
        robot = next(ln for ln in lines if f"MSE {i} {name} (robot units)" in ln)
        assert fmt_float(result["mse_per_dim"][i]) in normalized
        assert fmt_float(result["mse_robot_units"][i]) in robot


def test_a_piped_info_table_keeps_the_whole_sha256(fast_plus):
    out = _fasttok("info", "fast-plus").stdout
    assert fast_plus.sha256 in out


def test_on_a_narrow_terminal_cells_fold_instead_of_ending_in_an_ellipsis():
    from rich.console import Console

    from fasttok.normalize import compute_norm_stats
    from fasttok.readers import open_source
    from fasttok.stats import token_stats
    from fasttok.tokenizer import FastTokenizer
    from fasttok_cli.common import stats_table

    eps = open_source(LEROBOT_V3)
    res = token_stats(FastTokenizer.load("fast-plus"), eps, 8, norm=compute_norm_stats(eps),
                      normalization="a long sentence about where the statistics came from", fps=80.0)
    console = Console(width=30, force_terminal=True, no_color=True)
    with console.capture() as cap:
        console.print(stats_table([res], ["a-rather-long-column-label @ 8steps"]))
    assert "…" not in cap.get()
