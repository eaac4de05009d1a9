"""Shared helpers for the policy decoding tests: a hand-built id map, a tiny model, a prompt."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

PAD, BOS, EOS, NEXT = 0, 1, 2, 3
BASE = 10  # the action block starts here


class HandIdMap:
    """The contract's ActionIdMap for tests: model id = base + FAST id (like ``BlockIdMap``)."""

    def __init__(self, base: int, n_fast: int, eos_id: int, model_vocab_size: int) -> None:
        self.base, self.n_fast, self.eos_id, self.model_vocab_size = base, n_fast, eos_id, model_vocab_size

    def to_model(self, fast_ids):
        return fast_ids + self.base

    def to_fast(self, model_ids):
        return model_ids - self.base


class HandPaliGemmaMap:
    """openpi's π0-FAST mapping for tests: model id = vocab_size − 1 − 128 − FAST id."""

    def __init__(self, n_fast: int, eos_id: int = 1, vocab_size: int = 257152) -> None:
        self.n_fast, self.eos_id, self.model_vocab_size = n_fast, eos_id, vocab_size

    def to_model(self, fast_ids):
        return self.model_vocab_size - 1 - 128 - fast_ids

    def to_fast(self, model_ids):
        return self.model_vocab_size - 1 - 128 - model_ids


@lru_cache(maxsize=None)
def fast_plus_tables(m: int = 4, d: int = 2, B: int = 10, mode: str = "exact"):
    from fasttok.constraints import build_tables
    from fasttok.tokenizer import FastTokenizer

    return build_tables(FastTokenizer.load("fast-plus"), B=B, horizon_steps=m, action_dim=d, mode=mode)


@lru_cache(maxsize=None)
def tiny_model(n_fast: int = 2048, seed: int = 0, max_len: int = 64, logit_scale: float = 1.0):
    """(cfg, params) of the tiny config over BASE + n_fast ids; ``logit_scale`` sharpens the random model."""
    import jax

    from fasttok.policy.config import model_config
    from fasttok.policy.model import init_params

    cfg = model_config("tiny", vocab_size=BASE + n_fast, max_len=max_len)
    params = init_params(cfg, jax.random.key(seed))
    if logit_scale != 1.0:
        params = dict(params, embed=params["embed"] * logit_scale)
    return cfg, params


def prompt(rng: np.random.Generator, P: int = 6, b: int = 1):
    """A random prompt of ids below BASE: tokens int32 (b, P), ar_mask (0 then a causal last token), valid."""
    tokens = rng.integers(4, BASE, (b, P)).astype(np.int32)
    tokens[:, 0] = BOS
    ar = np.zeros((b, P), np.int32)
    ar[:, -1] = 1
    return tokens, ar, np.ones((b, P), bool)
