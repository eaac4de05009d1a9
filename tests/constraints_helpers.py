"""Shared helpers for the constraint tests: small trained tokenizers and a masked sampler."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from fasttok.testing.data import sine_chunks
from fasttok.tokenizer import FastTokenizer


@lru_cache(maxsize=None)
def trained_tokenizer(scale: float, seed: int, alphabet: str = "bytelevel", vocab: int = 400, h: int = 8, d: int = 3) -> FastTokenizer:
    """A small tokenizer trained on random smooth chunks (cached per process)."""
    rng = np.random.default_rng(seed)
    chunks = sine_chunks(rng, 1500, h, d, noise=0.08)
    return FastTokenizer.fit(chunks, vocab_size=vocab, scale=scale, alphabet=alphabet)


def sample_sequences(tables, n: int, rng: np.random.Generator, stop_p: float = 0.5, max_steps: int | None = None):
    """Sample n sequences: argmax of random logits over the allowed ids.

    A complete row stops with probability ``stop_p`` (always when nothing
    else is allowed). Returns (sequences, final state, stuck) where ``stuck``
    marks rows that were neither complete nor had any allowed token.
    """
    state = tables.initial_state(n)
    seqs: list[list[int]] = [[] for _ in range(n)]
    done = np.zeros(n, dtype=bool)
    stuck = np.zeros(n, dtype=bool)
    limit = tables.B + 2 if max_steps is None else max_steps
    for _ in range(limit):
        mask = tables.allowed(state)
        complete = tables.is_complete(state)
        any_ok = mask.any(axis=1)
        stop = complete & ((rng.random(n) < stop_p) | ~any_ok)
        stuck |= ~done & ~complete & ~any_ok
        done |= stop | stuck
        rows = np.flatnonzero(~done)
        if rows.size == 0:
            break
        logits = rng.standard_normal((rows.size, tables.vocab_size))
        logits[~mask[rows]] = -np.inf
        ids = logits.argmax(axis=1)
        sub = type(state)(state.step[rows], state.used[rows], state.auto[rows])
        nxt = tables.advance(sub, ids)
        state.step[rows], state.used[rows], state.auto[rows] = nxt.step, nxt.used, nxt.auto
        for r, t in zip(rows.tolist(), ids.tolist()):
            seqs[r].append(t)
    return seqs, state, stuck
