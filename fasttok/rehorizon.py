"""Re-horizon: use a tokenizer trained on long chunks (FAST+: 1 s) on short ones (m steps).

The BPE merges stay as they are (``tokenizer.json`` is byte-identical, so its
sha256 is unchanged); only ``time_horizon``/``action_dim`` in the config
change. ``--retrain`` refits the merges on the new horizon's chunks instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from fasttok.episodes import Episodes
from fasttok.horizon import seconds_to_steps
from fasttok.normalize import NormStats
from fasttok.stats import TokenStats, token_stats
from fasttok.tokenizer import FastTokenizer

DEFAULT_OLD_HORIZON_S = 1.0
TOO_FEW_CHUNKS = 100


def old_horizon_steps(tok: FastTokenizer, fps: float | None) -> tuple[int | None, str]:
    """The horizon the tokenizer was trained for: its config's ``time_horizon``, else 1 s at ``fps``."""
    if tok.time_horizon is not None:
        return tok.time_horizon, f"{tok.time_horizon} steps (time_horizon in processor_config.json)"
    if fps is None:
        return None, "1 s (config has no time_horizon), but no fps to express it in steps"
    steps = seconds_to_steps(DEFAULT_OLD_HORIZON_S, fps, "1s (the default old horizon)")
    return steps, f"1 s = {steps} steps at {fps:g} Hz (config has no time_horizon)"


def rehorizon(tok: FastTokenizer, horizon_steps: int, action_dim: int | None) -> FastTokenizer:
    """A copy configured for ``horizon_steps`` (and ``action_dim`` when given)."""
    changes: dict = {"time_horizon": int(horizon_steps)}
    if action_dim is not None:
        changes["action_dim"] = int(action_dim)
    return tok.with_config(**changes)


@dataclass
class HorizonComparison:
    """Side-by-side stats; ``labels[i]`` names ``results[i]``."""

    labels: list[str]
    results: list[TokenStats]
    warnings: list[str]


def compare_horizons(
    tokenizers: list[tuple[str, FastTokenizer, int, str]],
    episodes: Episodes,
    norm: NormStats,
    normalization: str,
    stride: int = 1,
    on_episode: Callable[[int], None] | None = None,
) -> HorizonComparison:
    """``tokenizers``: (label, tokenizer, horizon_steps, horizon_text) per column.

    ``on_episode(n_steps)`` is called after each episode of each column (progress bars).
    """
    labels, results, warnings = [], [], []
    for label, tok, steps, text in tokenizers:
        res = token_stats(
            tok, episodes, steps, norm=norm, normalization=normalization, stride=stride,
            source=episodes.source, horizon=text, fps=episodes.fps, fps_source=episodes.fps_source,
            dim_names=episodes.dim_names, on_episode=on_episode,
        )
        if res.n_chunks < TOO_FEW_CHUNKS:
            warnings.append(
                f"{label}: only {res.n_chunks} chunk(s) of {steps} steps "
                f"({res.n_short_episodes} of {res.n_episodes} episodes are shorter than the horizon); "
                "numbers at this horizon are not reliable"
            )
        labels.append(label)
        results.append(res)
    return HorizonComparison(labels, results, warnings)
