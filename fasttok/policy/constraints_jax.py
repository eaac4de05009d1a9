"""jit-able JAX versions of the constrained-decoding masks (the ``policy`` extra).

Pure lookups on device arrays, O(1) per (row, token) per step, batched over
trajectories (rows), no Python loop over tokens. Mirrors
:class:`fasttok.constraints.ConstraintTables`; a test checks equality on
random walks.

Usage::

    dev = DeviceTables.from_tables(ConstraintTables.load(DIR, tokenizer=tok))  # refuses other tokenizers
    state = initial_state(n)
    mask = allowed_mask(dev, state)            # (n, V) bool, EOS excluded
    state = advance(dev, state, token_ids, active=~done)  # token_ids (n,) int32; finished rows ignored
    state = reset_rows(state, rows)            # rows (n,) bool start a new chunk
    done = is_complete(dev, state)             # (n,) bool: emit EOS
    assert not state.invalid.any()             # an active row's id was outside [0, V)

Out-of-range ids cannot raise inside ``jit``: :func:`advance` sets the row's
``invalid`` flag instead (no clamping). The flag stays set; an invalid row
stops advancing, never completes, is never decodable and has no allowed id,
so check ``state.invalid`` after decoding (or every step) and treat those
rows as failures. (``jax.experimental.checkify`` would need every caller to
wrap its jitted function; a flag in the state costs nothing and composes.)
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from fasttok.errors import InputError, MissingExtraError

try:
    import jax
    import jax.numpy as jnp
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise MissingExtraError("policy", "jax") from exc


class DecodeState(NamedTuple):
    """Per-row decoding state: tokens emitted, capacity used, automaton state ((n,) int32 each),
    and ``invalid`` (n,) bool, set for good once an active row was given an id outside [0, V)."""

    step: Any
    used: Any
    auto: Any
    invalid: Any


@jax.tree_util.register_pytree_node_class
class DeviceTables:
    """Device copies of the tables; ``exact``, ``B``, ``C`` are static (part of the jit cache key).

    Arrays: ``C_v`` (V,) int32, ``T_DP`` (B+1, C+1) bool, ``next_t`` (S, V)
    int32 (automaton state after token v from state s), ``finish`` (B+1, S,
    C+1) bool. State 0 is idle. ``need`` (optional): the fewest tokens still
    needed after each token, (S, C+2, V) int16 in exact mode (indexed by
    automaton state and capacity used) or (C+2, V) in capacity mode, B+1 for
    "impossible" (``ConstraintTables._need_exact``/``_need_capacity``); with
    it the mask is one row gather and a compare per trajectory instead of a
    gather per (trajectory, token) — the same answer.

    ``row_need`` (R+1, V+1) int16 and ``row_next`` (R+1, V) int32: the
    *row-state* form a decode loop uses (:func:`row_mask`, :func:`row_advance`);
    a row state packs (automaton state, capacity used) into one int32, R =
    S·(C+2) of them plus an invalid sink R. Built by :meth:`from_tables`.
    """

    def __init__(self, C_v, T_DP, next_t, finish, need=None, row_need=None, row_next=None, *, exact: bool, B: int,
                 C: int) -> None:
        self.C_v, self.T_DP, self.next_t, self.finish, self.need = C_v, T_DP, next_t, finish, need
        self.row_need, self.row_next = row_need, row_next
        self.exact, self.B, self.C = bool(exact), int(B), int(C)

    @classmethod
    def from_tables(cls, tables, mode: str | None = None, *, row_masks: bool = True) -> "DeviceTables":
        """Copy a :class:`fasttok.constraints.ConstraintTables` to the default device.

        ``row_masks`` (default) also copies the ``need`` table, which makes
        :func:`allowed_mask` a row lookup (S·(C+2)·V int16 on the device).
        """
        mode = mode or tables.mode
        need = None
        if row_masks:
            need = jnp.asarray(tables._need_exact() if mode == "exact" else tables._need_capacity(), dtype=jnp.int16)
        row_need, row_next = row_tables(tables, mode)
        return cls(
            jnp.asarray(tables.C_v, dtype=jnp.int32),
            jnp.asarray(tables.T_DP, dtype=jnp.bool_),
            jnp.asarray(tables.next_state.T, dtype=jnp.int32),
            jnp.asarray(tables.finish, dtype=jnp.bool_),
            need,
            jnp.asarray(row_need),
            jnp.asarray(row_next),
            exact=(mode == "exact"),
            B=tables.B,
            C=tables.C,
        )

    @property
    def vocab_size(self) -> int:
        return int(self.C_v.shape[0])

    @property
    def sink(self) -> int:
        """The invalid row state R = S·(C+2): nothing but the terminator, never decodable, never left."""
        return int(self.next_t.shape[0]) * (self.C + 2)

    def tree_flatten(self):
        children = (self.C_v, self.T_DP, self.next_t, self.finish, self.need, self.row_need, self.row_next)
        return children, (self.exact, self.B, self.C)

    @classmethod
    def tree_unflatten(cls, aux, children):
        exact, B, C = aux
        return cls(*children, exact=exact, B=B, C=C)


def initial_state(n: int) -> DecodeState:
    """n fresh rows (all zeros, none invalid)."""
    z = jnp.zeros((n,), dtype=jnp.int32)
    return DecodeState(z, z, z, jnp.zeros((n,), dtype=jnp.bool_))


def is_complete(tables: DeviceTables, state: DecodeState):
    """(n,) bool: capacity exactly C and, in exact mode, the automaton idle (never for invalid rows)."""
    full = (state.used == tables.C) & ~state.invalid
    if tables.exact:
        return full & (state.auto == 0)
    return full


def allowed_mask(tables: DeviceTables, state: DecodeState):
    """(n, V) bool: ids each row may emit next (EOS excluded; nothing for invalid rows); see ``ConstraintTables.allowed``."""
    if tables.need is not None:
        used = jnp.clip(state.used, 0, tables.C + 1)
        need = tables.need[state.auto, used] if tables.exact else tables.need[used]  # (n, V): one row per trajectory
        ok = (need.astype(jnp.int32) <= (tables.B - 1 - state.step)[:, None]) & ~state.invalid[:, None]
        if tables.exact:
            ok = ok & ~is_complete(tables, state)[:, None]
        return ok
    rem_after = (tables.C - state.used)[:, None] - tables.C_v[None, :]
    r = jnp.clip(rem_after, 0, tables.C)
    left = jnp.clip(tables.B - state.step - 1, 0, tables.B)[:, None]
    live = ((state.step < tables.B) & ~state.invalid)[:, None]
    if tables.exact:
        nxt = tables.next_t[state.auto]  # (n, V)
        ok = tables.finish[left, nxt, r]
        live = live & ~is_complete(tables, state)[:, None]
    else:
        ok = tables.T_DP[left, r]
    return ok & (rem_after >= 0) & live


def advance(tables: DeviceTables, state: DecodeState, token_ids, active=None) -> DecodeState:
    """State after each row emits ``token_ids`` (n,) int32 (FAST ids in [0, V)).

    ``active`` (n,) bool (default: all rows): rows to advance; the others keep
    their state and their ids (EOS, −1 padding) are ignored. An active row
    whose id lies outside [0, V) is not advanced (nothing is clamped) and gets
    ``invalid`` set, for good; invalid rows never advance again.
    """
    ids = jnp.asarray(token_ids).astype(jnp.int32)
    rows = jnp.ones(ids.shape, dtype=jnp.bool_) if active is None else jnp.asarray(active, dtype=jnp.bool_)
    bad = rows & ((ids < 0) | (ids >= tables.vocab_size))
    invalid = state.invalid | bad
    go = rows & ~invalid
    safe = jnp.where(go, ids, 0)  # only looked up where go
    return DecodeState(
        step=jnp.where(go, state.step + 1, state.step),
        used=jnp.where(go, state.used + tables.C_v[safe], state.used),
        auto=jnp.where(go, tables.next_t[state.auto, safe], state.auto),
        invalid=invalid,
    )


def reset_rows(state: DecodeState, rows) -> DecodeState:
    """Rows where ``rows`` (n,) bool is True start a fresh chunk (zeros, ``invalid`` cleared); the others are kept."""
    return DecodeState(*(jnp.where(rows, jnp.zeros_like(a), a) for a in state))


def decodable(tables: DeviceTables, state: DecodeState):
    """(n,) bool: what decode will say about the tokens so far (either mode); False for invalid rows."""
    return (state.used == tables.C) & (state.auto == 0) & ~state.invalid


def masked_logits(tables: DeviceTables, state: DecodeState, logits):
    """``logits`` (n, V) with forbidden ids set to −inf (a convenience for samplers)."""
    return jnp.where(allowed_mask(tables, state), logits, -jnp.inf)


# ---------------------------------------------------------------------- row states (the decode loop's form)
def row_tables(tables, mode: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Numpy ``(row_need (R+1, V+1) int16, row_next (R+1, V) int32)`` of a ``ConstraintTables`` in ``mode``.

    A row state r = auto·(C+2) + min(used, C+1) (R = S·(C+2) of them) plus
    the invalid sink R. ``row_need[r, v]`` (v < V): the fewest tokens still
    needed after emitting v, B+1 if impossible, and B+1 for every id of a
    complete row (the terminator is forced there); ``row_need[r, V]``: the
    smallest of the row's action entries, so that the terminator is allowed
    exactly when no action id is (``left < row_need[r, V]``).
    ``row_next[r, v]``: the row state after emitting v (the sink stays).
    Capacity used never decreases (C_v ≥ 0), so clipping it at C+1 (any
    over-full row) changes no answer.
    """
    mode = mode or tables.mode
    exact = mode == "exact"
    S, C, V, B = tables.n_states, tables.C, tables.vocab_size, tables.B
    W = C + 2
    C_v = np.asarray(tables.C_v, dtype=np.int64)
    if C_v.min(initial=0) < 0:
        raise InputError("the tables' capacity per token C_v holds a negative count", hint="rebuild them with build-dp")
    need = tables._need_exact() if exact else np.broadcast_to(tables._need_capacity()[None], (S, W, V))
    need = np.array(need, dtype=np.int16)  # (S, C+2, V), a copy
    complete = np.arange(W)[None, :] == C  # (1, C+2); exact mode: idle automaton only
    complete = complete & (np.arange(S)[:, None] == 0) if exact else np.broadcast_to(complete, (S, W))
    need[complete] = B + 1
    row_need = np.full((S * W + 1, V + 1), B + 1, dtype=np.int16)
    row_need[:-1, :V] = need.reshape(S * W, V)
    row_need[:-1, V] = row_need[:-1, :V].min(axis=1)
    nxt_auto = np.asarray(tables.next_state, dtype=np.int64).T  # (S, V)
    nxt_used = np.minimum(np.arange(W)[:, None] + C_v[None, :], C + 1)  # (C+2, V)
    row_next = np.full((S * W + 1, V), S * W, dtype=np.int32)
    row_next[:-1] = (nxt_auto[:, None, :] * W + nxt_used[None, :, :]).reshape(S * W, V)
    return row_need, row_next


def row_of(tables: DeviceTables, state: DecodeState):
    """(n,) int32 row states of a :class:`DecodeState` (invalid rows → the sink)."""
    r = state.auto * (tables.C + 2) + jnp.clip(state.used, 0, tables.C + 1)
    return jnp.where(state.invalid, tables.sink, r).astype(jnp.int32)


def row_mask(tables: DeviceTables, row, step):
    """(..., V+1) bool: allowed ids, then the terminator (allowed when complete, and then alone; or when nothing
    else is), for row states ``row`` (...) int32 after ``step`` (...) int32 tokens.

    One row gather and one compare per trajectory; the same answer as
    :func:`fasttok.policy.masks.support_mask` on the matching ``DecodeState``.
    """
    left = (tables.B - 1 - step)[..., None]  # tokens still allowed after this one
    is_term = jnp.arange(tables.vocab_size + 1) == tables.vocab_size
    return (tables.row_need[row].astype(jnp.int32) <= left) != is_term


def row_advance(tables: DeviceTables, row, token_ids, active):
    """Row states (...) after active rows emit ``token_ids`` (...) int32; an id outside [0, V) sends its row to the
    sink (like :func:`advance`'s ``invalid``); inactive rows keep theirs."""
    ids = token_ids.astype(jnp.int32)
    ok = (ids >= 0) & (ids < tables.vocab_size)
    nxt = jnp.where(ok, tables.row_next[row, jnp.clip(ids, 0, tables.vocab_size - 1)], tables.sink)
    return jnp.where(active, nxt, row)


def row_decodable(tables: DeviceTables, row):
    """(n,) bool: the chunk so far decodes (automaton idle, capacity exactly C): row state C."""
    return row == tables.C


allowed_mask_jit = jax.jit(allowed_mask)
advance_jit = jax.jit(advance)
is_complete_jit = jax.jit(is_complete)
