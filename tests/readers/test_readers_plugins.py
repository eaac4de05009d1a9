"""Third-party readers through the ``fasttok.readers`` entry point group: a real plug-in installed into a temp site dir.

The plug-in (``tests/plugins/fasttok_csvact``) is copied into a site
directory with a ``*.dist-info`` (METADATA + entry_points.txt), which a
subprocess puts on its path: ``importlib.metadata`` finds it there as it would
an installed package.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
PLUGIN = Path(__file__).resolve().parents[1] / "plugins" / "fasttok_csvact"

ENTRY_POINTS = """\
[fasttok.readers]
csvact = fasttok_csvact:SPEC
tsvact = fasttok_csvact:tsv_spec
zz-missing = fasttok_csvact_nowhere:SPEC
zz-wrong = fasttok_csvact:not_a_spec
"""


def _site(tmp_path: Path) -> Path:
    site = tmp_path / "site"
    shutil.copytree(PLUGIN, site / "fasttok_csvact", ignore=shutil.ignore_patterns("__pycache__"))
    dist = site / "fasttok_csvact-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: fasttok-csvact\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(ENTRY_POINTS)
    return site


def _write(path: Path, episodes: list[np.ndarray], sep: str) -> None:
    blocks = ["\n".join(sep.join(f"{v:.6f}" for v in row) for row in a) for a in episodes]
    path.write_text("# two made-up episodes\n" + "\n\n".join(blocks) + "\n")


def _fasttok(site: Path, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "cli"), str(site)]), "NO_COLOR": "1"}
    return subprocess.run([sys.executable, "-m", "fasttok_cli.app", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=300)


def test_stats_reads_a_plugin_format_and_names_the_broken_plugins(tmp_path: Path):
    rng = np.random.default_rng(0)
    eps = [np.cumsum(rng.normal(0, 0.1, size=(n, 3)), axis=0) for n in (30, 25)]
    _write(tmp_path / "x.csvact", eps, ",")
    _write(tmp_path / "x.tsvact", eps, "\t")
    site = _site(tmp_path)

    runs = {}
    for name in ("x.csvact", "x.tsvact"):
        proc = _fasttok(site, "stats", name, "--horizon", "4steps", "--fps", "10", "--json", cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        runs[name] = json.loads(proc.stdout)["results"][0]
        # a broken plug-in is a warning naming it, never a crash
        assert "'zz-missing'" in proc.stderr and "fasttok_csvact_nowhere" in proc.stderr
        assert "'zz-wrong'" in proc.stderr and "not a fasttok.readers.ReaderSpec" in proc.stderr
        assert "warning: reader plug-in 'zz-missing'" in proc.stderr  # a warning line, as fasttok prints them
        assert "Traceback" not in proc.stderr and "ReaderPluginWarning" not in proc.stderr
    csv, tsv = runs["x.csvact"], runs["x.tsvact"]
    assert csv["source_info"]["format"] == "csvact" and tsv["source_info"]["format"] == "tsvact"
    assert csv["n_chunks"] == (30 - 4 + 1) + (25 - 4 + 1)
    assert csv["histogram"] == tsv["histogram"]  # the same numbers through either plug-in


def test_plugins_come_after_the_builtin_readers(tmp_path: Path):
    """Built-ins sniff first (a plug-in cannot take over .npz), plug-ins in entry point name order; the library
    reports a broken plug-in as a ReaderPluginWarning."""
    site = _site(tmp_path)
    code = ("import warnings\nfrom fasttok.readers import ReaderPluginWarning, readers\n"
            "with warnings.catch_warnings(record=True) as w:\n    warnings.simplefilter('always')\n"
            "    names = [r.name for r in readers()]\n"
            "print(','.join(names)); print(sorted(str(x.message).split()[2] for x in w "
            "if x.category is ReaderPluginWarning))")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(site)])}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    names, broken = proc.stdout.strip().splitlines()
    assert names == "npz,npy,parquet,lerobot,mcap,rosbag,csvact,tsvact"
    assert broken == str(["'zz-missing'", "'zz-wrong'"])


def test_unknown_format_lists_the_plugin_formats(tmp_path: Path):
    site = _site(tmp_path)
    (tmp_path / "x.unknown").write_text("1,2\n")
    proc = _fasttok(site, "stats", "x.unknown", "--horizon", "4steps", "--fps", "10", cwd=tmp_path)
    assert proc.returncode == 2
    assert "not a recognized source" in proc.stderr and ".csvact (comma-separated steps" in proc.stderr
