"""Shared fixtures: small generated data, the bundled FAST+, CLI runner."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("NO_COLOR", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "true")

FIXTURES = Path(__file__).parent / "fixtures"
LEROBOT_V3 = FIXTURES / "metaworld-lerobot-v3"


def smooth_chunks(rng: np.random.Generator, n: int, h: int, d: int, step: float = 0.1) -> np.ndarray:
    """(n, h, d) random-walk chunks clipped to [-1, 1] (Meta-World-like smoothness)."""
    start = rng.uniform(-0.8, 0.8, size=(n, 1, d))
    walk = np.cumsum(rng.normal(0, step, size=(n, h, d)), axis=1)
    return np.clip(start + walk, -1.0, 1.0)


def smooth_episodes(rng: np.random.Generator, n: int, d: int, lo: int = 60, hi: int = 200) -> list[np.ndarray]:
    """Episodes (T_i, d) in 'robot units' (not normalized): smooth sines plus noise."""
    eps = []
    for _ in range(n):
        t = np.arange(rng.integers(lo, hi))[:, None]
        freq = rng.uniform(0.01, 0.08, size=(1, d))
        amp = rng.uniform(0.2, 3.0, size=(1, d))
        eps.append(amp * np.sin(2 * np.pi * freq * t + rng.uniform(0, 6, size=(1, d))) + rng.normal(0, 0.02, (len(t), d)))
    return eps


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
    eps = smooth_episodes(rng, 24, 7)
    path = tmp_path / "eps.npz"
    np.savez(path, **{f"episode_{i}": e for i, e in enumerate(eps)}, fps=np.array(80.0))
    return path, eps
