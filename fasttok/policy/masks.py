"""Constraint masks in the model's vocabulary, through an action id map (the ``policy`` extra).

The ``build-dp`` tables speak FAST ids (0 … V_fast − 1). A model speaks its
own vocabulary, where the FAST ids are a declared block (``BlockIdMap``:
model id = base + FAST id) or, for openpi's π0-FAST, mapped into
PaliGemma's vocabulary (``PaliGemmaIdMap``). Anything with the contract's
``ActionIdMap`` interface works: ``to_model(fast_ids)``, ``n_fast``,
``eos_id``, ``model_vocab_size``.

Two views of the same mask:

* the *support* view, used by :mod:`fasttok.policy.decode`: the model's
  logits gathered at the action ids plus one terminator column,
  (n, n_fast + 1). Sampling over it never looks at the rest of the
  vocabulary, so the cost does not grow with a large model vocabulary;
* the *model-space* view, (n, model_vocab_size) bool, for a decoder that
  samples over its whole vocabulary (e.g. an openpi decoder driven by our
  tables): :func:`model_mask`.

Modes: ``exact`` and ``capacity`` (the tables' rules; the terminator is
allowed exactly when the chunk is complete, and then forced), ``none`` (no
table: any action id or the terminator; only the hard stop at B applies).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fasttok.errors import InputError, MissingExtraError

try:
    import jax.numpy as jnp
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise MissingExtraError("policy", "jax") from exc

from fasttok.policy import constraints_jax as cj

MASK_MODES: tuple[str, ...] = ("exact", "capacity", "none")


def check_mode(mode: str) -> str:
    if mode not in MASK_MODES:
        raise InputError(f"unknown constraint mode '{mode}'", hint=f"use one of {', '.join(MASK_MODES)}")
    return mode


def support_ids(id_map: Any, n_fast: int | None = None) -> np.ndarray:
    """(n_fast,) int32: the model id of every FAST id 0 … n_fast − 1, checked against the model vocabulary."""
    n = int(id_map.n_fast if n_fast is None else n_fast)
    if n != int(id_map.n_fast):
        raise InputError(
            f"the constraint tables cover {n} FAST ids but the model's id map declares {id_map.n_fast}",
            hint="use tables built for this policy's tokenizer",
        )
    ids = np.asarray(id_map.to_model(np.arange(n, dtype=np.int64)), dtype=np.int64).reshape(-1)
    V = int(id_map.model_vocab_size)
    if ids.shape != (n,) or ids.min() < 0 or ids.max() >= V:
        raise InputError(f"the id map sends FAST ids outside the model vocabulary [0, {V})")
    if np.unique(ids).size != n:
        raise InputError("the id map sends two FAST ids to the same model id")
    return ids.astype(np.int32)


def device_tables(tables, mode: str):
    """``DeviceTables`` for ``mode`` (None for ``none``); refuses a missing or infeasible table."""
    check_mode(mode)
    if mode == "none":
        return None
    if tables is None:
        raise InputError(f"constraint mode '{mode}' needs the build-dp tables", hint="pass tables or use mode none")
    if not tables.feasible(mode):
        raise InputError(f"the tables' B = {tables.B} cannot fill a chunk in {mode} mode", hint="rebuild with a larger B")
    return cj.DeviceTables.from_tables(tables, mode=mode)


def support_logits(logits, support, term_ids):
    """logits (..., V_model) → (..., n_fast + 1): the action ids' logits, then each row's terminator logit.

    ``support`` (n_fast,) int32 model ids; ``term_ids`` (...,) int32 (the
    terminator of each row's current chunk: EOS, or ``Next Action:``).
    """
    act = jnp.take(logits, support, axis=-1)
    term = jnp.take_along_axis(logits, term_ids[..., None].astype(jnp.int32), axis=-1)
    return jnp.concatenate([act, term], axis=-1)


def support_mask(tables, state: cj.DecodeState, n_fast: int, B: int):
    """(n, n_fast + 1) bool: allowed action ids, then the terminator column; never all False.

    Constrained (``tables`` a ``DeviceTables``): the tables' mask; the
    terminator exactly when the chunk is complete, and then alone (forced).
    A row with nothing allowed (B spent; impossible in exact mode) gets the
    terminator so that it stops; :func:`chunk_valid` marks it invalid.
    ``none`` (``tables`` None): every action id while fewer than B were
    emitted, the terminator always; at B only the terminator.
    """
    if tables is None:
        n = state.step.shape[0]
        live = jnp.broadcast_to((state.step < B)[:, None], (n, n_fast))
        return jnp.concatenate([live, jnp.ones((n, 1), bool)], axis=-1)
    act = cj.allowed_mask(tables, state)
    complete = cj.is_complete(tables, state)
    act = act & ~complete[:, None]
    term = complete | ~act.any(axis=-1)
    return jnp.concatenate([act, term[:, None]], axis=-1)


def step_mask(tables, row, step, n_fast: int, B: int):
    """(..., n_fast + 1) bool: :func:`support_mask` in the decode loop's row-state form (``cj.row_mask``).

    ``row`` (...) int32 row states (``cj.row_of``; None without tables),
    ``step`` (...) int32 action tokens emitted in the current chunk.
    """
    if tables is None:
        return (step[..., None] < B) | (jnp.arange(n_fast + 1) == n_fast)
    return cj.row_mask(tables, row, step)


def chunk_valid(tables, state: cj.DecodeState):
    """(n,) bool: the chunk's tokens decode to exactly C coefficients (constrained modes; ``none``: unknown → True)."""
    if tables is None:
        return jnp.ones(state.step.shape, bool)
    return cj.decodable(tables, state)


def model_mask(tables, state: cj.DecodeState, support, eos_id: int, model_vocab_size: int):
    """(n, model_vocab_size) bool: the same mask scattered into the model's vocabulary (EOS at ``eos_id``).

    For decoders that sample over their whole vocabulary (openpi's
    π0-FAST through ``PaliGemmaIdMap``). Every id outside the action block
    and EOS is forbidden.
    """
    sm = support_mask(tables, state, support.shape[0], tables.B)
    n = sm.shape[0]
    out = jnp.zeros((n, model_vocab_size), bool)
    out = out.at[:, support].set(sm[:, :-1])
    return out.at[:, eos_id].set(sm[:, -1])


def to_model_ids(choice, support, term_ids):
    """Support index (n,) → model id: ``support[choice]`` for action ids, the row's terminator for the last column."""
    n_fast = support.shape[0]
    return jnp.where(choice < n_fast, jnp.take(support, jnp.clip(choice, 0, n_fast - 1)), term_ids).astype(jnp.int32)
