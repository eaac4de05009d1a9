"""The README's Python snippet runs as written, against the artifacts its own shell examples write.

The README's ``fasttok re-horizon`` and ``fasttok build-dp`` example lines are run as written in a
scratch directory where ``droid.mcap`` is a bundled ROS2 MCAP sample (4 dims at 80 Hz instead of
DROID's 8 at 15 Hz); then every ```python block is executed there, with only ``policy_logits``
supplied (random logits stand in for a model).
"""

from __future__ import annotations

import re
import shlex
import shutil
from pathlib import Path

import numpy as np

ROOT = Path(__file__).parents[2]
README = ROOT / "README.md"
LOG = ROOT / "datasets" / "samples" / "mcap-ros2" / "pick-place-v3.mcap"


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README.read_text(), re.S)


def _example_commands(*subcommands: str) -> list[list[str]]:
    """The README's shell example lines for ``subcommands`` (comments stripped), as argv lists."""
    out = []
    for block in _blocks("bash"):
        for line in block.splitlines():
            argv = shlex.split(line, comments=True)
            if len(argv) > 1 and argv[0] == "fasttok" and argv[1] in subcommands:
                out.append(argv[1:])
    return out


def test_readme_python_snippets_run_as_written(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    shutil.copy(LOG, tmp_path / "droid.mcap")
    commands = _example_commands("re-horizon", "build-dp")
    assert [c[0] for c in commands] == ["re-horizon", "build-dp"], commands
    for argv in commands:
        code, _, err = run_cli(*argv)
        assert code == 0, (argv, err)
    blocks = _blocks("python")
    assert blocks, "the README has no Python snippet"
    rng = np.random.default_rng(0)
    for block in blocks:
        env: dict = {}
        env["policy_logits"] = lambda *_, env=env: rng.standard_normal((env["n"], env["tok"].vocab_size))
        exec(compile(block, "README.md", "exec"), env)  # noqa: S102 - our own README
    # the snippet really normalized, encoded, decoded and ran the constrained loop
    tok = env["tok"]
    assert tok.norm_stats is not None and env["chunks"].shape[1:] == (tok.time_horizon, tok.action_dim)
    assert env["res"].valid.all() and np.abs(env["chunks"]).max() <= 1
    assert np.mean((env["res"].actions - env["chunks"]) ** 2) < 1e-3  # FAST+'s reconstruction error
    np.testing.assert_array_equal(env["actions"], tok.norm_stats.denormalize(env["res"].actions))
    assert len(env["seqs"]) == env["n"] and all(env["seqs"])
