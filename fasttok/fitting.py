"""Fit normalization stats and a FAST tokenizer on episodes, judged on held-out ones."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Literal

import numpy as np

from fasttok.chunks import normalized_windows
from fasttok.episodes import Episodes
from fasttok.errors import InputError
from fasttok.normalize import NormStats
from fasttok.normstats import resolve_norm_stats
from fasttok.stats import TokenStats, token_stats
from fasttok.tokenizer import FastTokenizer


@dataclass
class ChunkSample:
    """Normalized training chunks (N, H, d) and what was counted on the way."""

    chunks: np.ndarray
    n_windows: int
    n_clipped: int
    n_nonfinite_dropped: int
    n_short_episodes: int


def sample_chunks(
    episodes: Iterable[np.ndarray],
    horizon_steps: int,
    norm: NormStats,
    *,
    stride: int = 1,
    max_chunks: int = 200_000,
    seed: int = 0,
) -> ChunkSample:
    """Every full window (at ``stride``) of every episode, normalized; at most ``max_chunks``.

    When there are more windows, a uniform random subset is kept by repeated
    halving as the stream goes (deterministic for a fixed ``seed``); memory
    stays below about 2 × max_chunks chunks.
    """
    rng = np.random.default_rng(seed)
    kept: list[np.ndarray] = []
    n_kept = n_windows = clipped = nonfinite = short = 0
    keep_prob = 1.0
    for ep in episodes:
        a = np.asarray(ep, dtype=np.float64)
        if len(a) < horizon_steps:
            short += 1
            continue
        w, c, dropped = normalized_windows(a, horizon_steps, stride, norm.normalize)
        clipped += c
        nonfinite += dropped
        n_windows += len(w)
        if keep_prob < 1.0:
            w = w[rng.random(len(w)) < keep_prob]
        if len(w):
            kept.append(np.array(w))
            n_kept += len(w)
        while n_kept > 2 * max_chunks:
            keep_prob /= 2
            kept = [k[rng.random(len(k)) < 0.5] for k in kept]
            n_kept = sum(len(k) for k in kept)
    if not kept:
        raise InputError(
            f"no chunk of {horizon_steps} steps: all {short} episode(s) are shorter than the horizon",
            hint="use a shorter --horizon",
        )
    chunks = np.concatenate(kept)
    if len(chunks) > max_chunks:
        chunks = chunks[np.sort(rng.choice(len(chunks), max_chunks, replace=False))]
    return ChunkSample(chunks, n_windows, clipped, nonfinite, short)


@dataclass
class TrainResult:
    tokenizer: FastTokenizer
    norm: NormStats
    train: TokenStats
    val: TokenStats | None
    sample: ChunkSample
    info: dict[str, Any] = field(default_factory=dict)


def train_tokenizer(
    episodes: Episodes,
    horizon_steps: int,
    *,
    vocab_size: int = 1024,
    scale: float = 10.0,
    norm_mode: Literal["quantile", "zscore"] = "quantile",
    val_fraction: float = 0.1,
    seed: int = 0,
    stride: int = 1,
    alphabet: Literal["bytelevel", "reference"] = "bytelevel",
    min_frequency: int = 2,
    max_train_chunks: int = 200_000,
    horizon_text: str | None = None,
    on_stage: Callable[[str], None] | None = None,
    code_start: Literal["letters", "data"] | None = None,
    on_warning: Callable[[str], None] | None = None,
    show_progress: bool = False,
) -> TrainResult:
    """Split episodes, fit normalization on the training ones, fit the BPE, evaluate both splits.

    With fewer than 2 episodes there is nothing to hold out: a warning says so
    and only the training episodes are evaluated.
    """
    say = on_stage or (lambda _msg: None)
    warn = on_warning or (lambda _msg: None)
    if val_fraction > 0 and episodes.count() < 2:
        warn(f"{episodes.source} has {episodes.count()} episode(s): nothing to hold out, so no held-out evaluation")
        val_fraction = 0.0
    if val_fraction > 0:
        train_eps, val_eps = episodes.split(val_fraction, seed=seed)
    else:
        train_eps, val_eps = episodes, None
    say(f"normalization stats ({norm_mode}, exact) on {train_eps.count()} training episodes")
    norm = resolve_norm_stats("source", episodes=episodes, fit_on=train_eps, mode=norm_mode).stats
    sample = sample_chunks(train_eps, horizon_steps, norm, stride=stride, max_chunks=max_train_chunks, seed=seed)
    say(f"training the BPE on {len(sample.chunks)} chunks of {horizon_steps} steps")
    tok = FastTokenizer.fit(
        sample.chunks,
        vocab_size=vocab_size,
        scale=scale,
        min_frequency=min_frequency,
        alphabet=alphabet,
        code_start=code_start,
        show_progress=show_progress,
        norm_stats=norm,
    )
    common = dict(
        horizon=horizon_text or f"{horizon_steps}steps",
        fps=episodes.fps,
        fps_source=episodes.fps_source,
        dim_names=episodes.dim_names,
        stride=stride,
        normalization=f"{norm_mode} stats fitted on the training episodes",
    )
    say("evaluating on training episodes")
    train_stats = token_stats(tok, train_eps, horizon_steps, norm=norm, source=f"{episodes.source} [train]", **common)
    val_stats = None
    if val_eps is not None:
        say("evaluating on held-out episodes")
        val_stats = token_stats(tok, val_eps, horizon_steps, norm=norm, source=f"{episodes.source} [held_out]", **common)
    info = {
        "alphabet_size": int(tok.max_token - tok.min_coefficient + 1),
        "first_code_point": int(tok.min_coefficient - tok.min_token),
        "distinct_coefficients_seen": int(np.unique(tok.quantize(sample.chunks)).size),
        "n_dead_ids": int(tok.dead_ids().size),
        "vocab_size": tok.vocab_size,
        "requested_vocab_size": int(vocab_size),
        "stopped_early": tok.vocab_size < vocab_size,
        "n_train_episodes": train_eps.count(),
        "n_held_out_episodes": val_eps.count() if val_eps is not None else 0,
        "n_train_chunks_used": int(len(sample.chunks)),
        "n_train_windows": int(sample.n_windows),
        "seed": seed,
    }
    return TrainResult(tok, norm, train_stats, val_stats, sample, info)
