"""The JAX masks equal the numpy ones on random walks, under jax.jit."""

from __future__ import annotations

import jax  # the policy extra: installed by `make test` (fasttok[dev]); a missing one must fail, not skip
import jax.numpy as jnp  # noqa: E402
import numpy as np
import pytest
from constraints_helpers import trained_tokenizer  # noqa: E402

from fasttok.constraints import build_tables  # noqa: E402
from fasttok.policy import constraints_jax as cj  # noqa: E402
from fasttok.tokenizer import FastTokenizer  # noqa: E402


@pytest.mark.parametrize("row_masks", [True, False])
@pytest.mark.parametrize("mode", ["exact", "capacity"])
@pytest.mark.parametrize("which", ["fast-plus", "scale100"])
def test_jax_matches_numpy_on_random_walks(mode, which, row_masks):
    tok = FastTokenizer.load("fast-plus") if which == "fast-plus" else trained_tokenizer(100, 1)
    m, d, B = (6, 4, 16) if which == "fast-plus" else (4, 3, 12)
    tables = build_tables(tok, B=B, horizon_steps=m, action_dim=d, mode=mode)
    dev = cj.DeviceTables.from_tables(tables, row_masks=row_masks)  # the row lookup and the per-token gather agree
    assert (dev.need is not None) == row_masks
    allowed = jax.jit(cj.allowed_mask)
    advance = jax.jit(cj.advance)
    complete = jax.jit(cj.is_complete)
    rng = np.random.default_rng(0)
    n = 64
    np_state = tables.initial_state(n)
    jx_state = cj.initial_state(n)
    for _ in range(B + 1):
        np_mask = tables.allowed(np_state)
        jx_mask = np.asarray(allowed(dev, jx_state))
        np.testing.assert_array_equal(jx_mask, np_mask)
        np.testing.assert_array_equal(np.asarray(complete(dev, jx_state)), tables.is_complete(np_state))
        np.testing.assert_array_equal(np.asarray(cj.decodable(dev, jx_state)), tables.decodable(np_state))
        # mostly allowed tokens, sometimes any token (the dead state must agree too)
        logits = rng.standard_normal((n, tables.vocab_size))
        masked = np.where(np_mask, logits, -np.inf)
        ids = np.where(np_mask.any(1) & (rng.random(n) < 0.9), masked.argmax(1), rng.integers(0, tables.vocab_size, n))
        np_state = tables.advance(np_state, ids, check=False)  # forbidden ids on purpose
        jx_state = advance(dev, jx_state, jnp.asarray(ids, dtype=jnp.int32))
        for a, b in zip(jx_state, (np_state.step, np_state.used, np_state.auto)):
            np.testing.assert_array_equal(np.asarray(a), b)


def test_masked_logits_and_static_mode():
    tok = FastTokenizer.load("fast-plus")
    tables = build_tables(tok, B=16, horizon_steps=6, action_dim=4)
    exact = cj.DeviceTables.from_tables(tables)
    cap = cj.DeviceTables.from_tables(tables, mode="capacity")
    state = cj.initial_state(2)
    logits = jnp.zeros((2, tables.vocab_size))
    out = jax.jit(cj.masked_logits)(exact, state, logits)
    assert np.isneginf(np.asarray(out)).sum() == 2 * (~tables.allowed(tables.initial_state(1))[0]).sum()
    # capacity mode allows strictly more at the start on FAST+ (it ignores the automaton)
    assert np.asarray(cj.allowed_mask_jit(cap, state)).sum() > np.asarray(cj.allowed_mask_jit(exact, state)).sum()


def test_active_rows_and_out_of_range_ids_set_invalid():
    """Finished rows carry EOS or −1 without effect; an active row's bad id sets ``invalid`` (no clamping)."""
    tok = FastTokenizer.load("fast-plus")
    tables = build_tables(tok, B=16, horizon_steps=6, action_dim=4)
    dev = cj.DeviceTables.from_tables(tables)
    advance = jax.jit(cj.advance)
    V = tables.vocab_size

    def allowed_id(state) -> np.ndarray:
        """(n,) the first id each row may emit (all rows here can still continue)."""
        return np.asarray(cj.allowed_mask_jit(dev, state)).argmax(axis=1).astype(np.int32)

    state = advance(dev, cj.initial_state(4), allowed_id(cj.initial_state(4)))
    np_state = tables.advance(tables.initial_state(4), allowed_id(cj.initial_state(4)))
    # inactive rows: EOS (= V) and −1 are ignored, exactly as the numpy advance does
    ids = allowed_id(state)
    ids[1], ids[2] = V, -1
    active = np.array([True, False, False, True])
    nxt = advance(dev, state, jnp.asarray(ids), jnp.asarray(active))
    np_nxt = tables.advance(np_state, ids, active=active)
    for a, b in zip(nxt[:3], (np_nxt.step, np_nxt.used, np_nxt.auto)):
        np.testing.assert_array_equal(np.asarray(a), b)
    assert not np.asarray(nxt.invalid).any()
    # active rows with ids outside [0, V): flagged, not advanced, and the flag stays
    ids = allowed_id(state)
    ids[1:] = [V, -1, V + 7]
    bad = advance(dev, state, jnp.asarray(ids))
    np.testing.assert_array_equal(np.asarray(bad.invalid), [False, True, True, True])
    np.testing.assert_array_equal(np.asarray(bad.step), [2, 1, 1, 1])
    for a, b in ((bad.used, state.used), (bad.auto, state.auto)):
        np.testing.assert_array_equal(np.asarray(a)[1:], np.asarray(b)[1:])
    later = advance(dev, bad, jnp.asarray(allowed_id(bad)))
    np.testing.assert_array_equal(np.asarray(later.invalid), [False, True, True, True])
    np.testing.assert_array_equal(np.asarray(later.step), [3, 1, 1, 1])
    assert not np.asarray(cj.allowed_mask_jit(dev, later))[1:].any()
    assert not np.asarray(cj.is_complete_jit(dev, later))[1:].any()
    assert not np.asarray(cj.decodable(dev, later))[1:].any()


@pytest.mark.parametrize("mode", ["exact", "capacity"])
@pytest.mark.parametrize("which", ["fast-plus", "scale100"])
def test_row_state_mask_equals_the_support_mask_on_random_states(mode, which):
    """The decode loop's precomputed row-state mask (one gather + compare) is the support mask it replaced, on
    random (automaton state, capacity, step, invalid) including over-full and invalid rows; its advance and
    decodability agree with ``advance``/``decodable`` on random walks with forbidden and out-of-range ids."""
    from fasttok.policy.masks import support_mask

    tok = FastTokenizer.load("fast-plus") if which == "fast-plus" else trained_tokenizer(100, 1)
    m, d, B = (6, 4, 16) if which == "fast-plus" else (4, 3, 12)
    tables = build_tables(tok, B=B, horizon_steps=m, action_dim=d, mode=mode)
    dev = cj.DeviceTables.from_tables(tables)
    V, C, S = tables.vocab_size, tables.C, tables.n_states
    assert dev.row_need.shape == (S * (C + 2) + 1, V + 1) and dev.sink == S * (C + 2)
    rng = np.random.default_rng(1)
    n = 512
    state = cj.DecodeState(
        step=jnp.asarray(rng.integers(0, B + 1, n), jnp.int32),
        used=jnp.asarray(np.where(rng.random(n) < 0.3, C, rng.integers(0, C + 4, n)), jnp.int32),  # many full rows
        auto=jnp.asarray(np.where(rng.random(n) < 0.5, 0, rng.integers(0, S, n)), jnp.int32),
        invalid=jnp.asarray(rng.random(n) < 0.1),
    )
    row = jax.jit(cj.row_of)(dev, state)
    new = np.asarray(jax.jit(cj.row_mask)(dev, row, state.step))
    old = np.asarray(jax.jit(support_mask, static_argnums=(2, 3))(dev, state, V, B))
    np.testing.assert_array_equal(new, old)
    assert new[:, -1].any() and new[:, :-1].any() and (new[:, -1] & ~new[:, :-1].any(1)).any()
    np.testing.assert_array_equal(np.asarray(cj.row_decodable(dev, row)), np.asarray(cj.decodable(dev, state)))

    advance, row_advance = jax.jit(cj.advance), jax.jit(cj.row_advance)
    state, row = cj.initial_state(n), jnp.zeros((n,), jnp.int32)
    for _ in range(B + 2):
        mask = np.asarray(cj.row_mask(dev, row, state.step))
        np.testing.assert_array_equal(mask, np.asarray(support_mask(dev, state, V, B)))
        logits = np.where(mask[:, :-1], rng.standard_normal((n, V)), -np.inf)
        ids = np.where(rng.random(n) < 0.85, logits.argmax(1), rng.integers(-2, V + 3, n)).astype(np.int32)
        forced = ~mask[:, :-1].any(1)  # the terminator alone: such rows mostly stop (sometimes go on regardless)
        active = jnp.asarray((rng.random(n) < 0.9) & (~forced | (rng.random(n) < 0.1)))
        state = advance(dev, state, jnp.asarray(ids), active)
        row = row_advance(dev, row, jnp.asarray(ids), active)
        np.testing.assert_array_equal(np.asarray(row), np.asarray(cj.row_of(dev, state)))
        np.testing.assert_array_equal(np.asarray(cj.row_decodable(dev, row)), np.asarray(cj.decodable(dev, state)))
    assert np.asarray(state.invalid).any() and (np.asarray(state.used) == C).any()  # the walk reached both ends
