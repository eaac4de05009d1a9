"""jit-able JAX versions of the constrained-decoding masks (the ``policy`` extra).

Pure lookups on device arrays, O(1) per (row, token) per step, batched over
trajectories (rows), no Python loop over tokens. Mirrors
:class:`fasttok.constraints.ConstraintTables`; a test checks equality on
random walks.

Usage::

    dev = DeviceTables.from_tables(ConstraintTables.load(DIR, tokenizer=tok))  # refuses other tokenizers
    state = initial_state(n)
    mask = allowed_mask(dev, state)            # (n, V) bool, EOS excluded
    state = advance(dev, state, token_ids)     # token_ids (n,) int32 (active= keeps finished rows)
    state = reset_rows(state, rows)            # rows (n,) bool start a new chunk
    done = is_complete(dev, state)             # (n,) bool: emit EOS
"""

from __future__ import annotations

from typing import Any, NamedTuple

from fasttok.errors import MissingExtraError

try:
    import jax
    import jax.numpy as jnp
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise MissingExtraError("policy", "jax") from exc


class DecodeState(NamedTuple):
    """Per-row decoding state, each (n,) int32: tokens emitted, capacity used, automaton state."""

    step: Any
    used: Any
    auto: Any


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
    """

    def __init__(self, C_v, T_DP, next_t, finish, need=None, *, exact: bool, B: int, C: int) -> None:
        self.C_v, self.T_DP, self.next_t, self.finish, self.need = C_v, T_DP, next_t, finish, need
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
        return cls(
            jnp.asarray(tables.C_v, dtype=jnp.int32),
            jnp.asarray(tables.T_DP, dtype=jnp.bool_),
            jnp.asarray(tables.next_state.T, dtype=jnp.int32),
            jnp.asarray(tables.finish, dtype=jnp.bool_),
            need,
            exact=(mode == "exact"),
            B=tables.B,
            C=tables.C,
        )

    @property
    def vocab_size(self) -> int:
        return int(self.C_v.shape[0])

    def tree_flatten(self):
        return (self.C_v, self.T_DP, self.next_t, self.finish, self.need), (self.exact, self.B, self.C)

    @classmethod
    def tree_unflatten(cls, aux, children):
        exact, B, C = aux
        return cls(*children, exact=exact, B=B, C=C)


def initial_state(n: int) -> DecodeState:
    """n fresh rows (all zeros)."""
    z = jnp.zeros((n,), dtype=jnp.int32)
    return DecodeState(z, z, z)


def is_complete(tables: DeviceTables, state: DecodeState):
    """(n,) bool: capacity exactly C and, in exact mode, the automaton idle."""
    full = state.used == tables.C
    if tables.exact:
        return full & (state.auto == 0)
    return full


def allowed_mask(tables: DeviceTables, state: DecodeState):
    """(n, V) bool: ids each row may emit next (EOS excluded); see ``ConstraintTables.allowed``."""
    if tables.need is not None:
        used = jnp.clip(state.used, 0, tables.C + 1)
        need = tables.need[state.auto, used] if tables.exact else tables.need[used]  # (n, V): one row per trajectory
        ok = need.astype(jnp.int32) <= (tables.B - 1 - state.step)[:, None]
        if tables.exact:
            ok = ok & ~is_complete(tables, state)[:, None]
        return ok
    rem_after = (tables.C - state.used)[:, None] - tables.C_v[None, :]
    r = jnp.clip(rem_after, 0, tables.C)
    left = jnp.clip(tables.B - state.step - 1, 0, tables.B)[:, None]
    live = (state.step < tables.B)[:, None]
    if tables.exact:
        nxt = tables.next_t[state.auto]  # (n, V)
        ok = tables.finish[left, nxt, r]
        live = live & ~is_complete(tables, state)[:, None]
    else:
        ok = tables.T_DP[left, r]
    return ok & (rem_after >= 0) & live


def advance(tables: DeviceTables, state: DecodeState, token_ids, active=None) -> DecodeState:
    """State after each row emits ``token_ids`` (n,) int32 (FAST ids in [0, V)).

    ``active`` (n,) bool, optional: only those rows advance; the others keep
    their state (their ids are ignored and may be out of range).
    """
    ids = jnp.clip(token_ids.astype(jnp.int32), 0, tables.vocab_size - 1)
    new = DecodeState(
        step=state.step + 1,
        used=state.used + tables.C_v[ids],
        auto=tables.next_t[state.auto, ids],
    )
    if active is None:
        return new
    return DecodeState(*(jnp.where(active, a, b) for a, b in zip(new, state)))


def reset_rows(state: DecodeState, rows) -> DecodeState:
    """Rows where ``rows`` (n,) bool is True start a fresh chunk (all zeros); the others are kept."""
    return DecodeState(*(jnp.where(rows, 0, a) for a in state))


def decodable(tables: DeviceTables, state: DecodeState):
    """(n,) bool: what decode will say about the tokens so far (either mode)."""
    return (state.used == tables.C) & (state.auto == 0)


def masked_logits(tables: DeviceTables, state: DecodeState, logits):
    """``logits`` (n, V) with forbidden ids set to −inf (a convenience for samplers)."""
    return jnp.where(allowed_mask(tables, state), logits, -jnp.inf)


allowed_mask_jit = jax.jit(allowed_mask)
advance_jit = jax.jit(advance)
is_complete_jit = jax.jit(is_complete)
