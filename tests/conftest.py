"""Shared fixtures: the bundled FAST+, a CLI runner, a small .npz (data from fasttok.testing.data)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from fasttok.testing.data import sine_episodes

os.environ.setdefault("NO_COLOR", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "true")

FIXTURES = Path(__file__).parent / "fixtures"
LEROBOT_V3 = FIXTURES / "metaworld-lerobot-v3"


@pytest.fixture(scope="session")
def fast_plus():
    from fasttok.tokenizer import FastTokenizer

    return FastTokenizer.load("fast-plus")


@pytest.fixture()
def run_cli(capsys):
    """Run the fasttok CLI in-process: returns (exit_code, stdout, stderr)."""
    from fasttok_cli.app import main

    def run(*args: str):
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:  # pragma: no cover - main returns codes
            code = exc.code
        captured = capsys.readouterr()
        return code, captured.out, captured.err

    return run


@pytest.fixture()
def episodes_npz(tmp_path):
    """An .npz of 24 smooth 7-d episodes at 80 Hz (one array per episode)."""
    rng = np.random.default_rng(3)
    eps = sine_episodes(rng, 24, 7)
    path = tmp_path / "eps.npz"
    np.savez(path, **{f"episode_{i}": e for i, e in enumerate(eps)}, fps=np.array(80.0))
    return path, eps
