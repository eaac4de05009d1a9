"""The two-level inverse-CDF sampler picks what a plain inverse CDF picks, and never a zero-weight id."""

from __future__ import annotations

import jax  # the policy extra: a missing one must fail, not skip
import jax.numpy as jnp
import numpy as np
import pytest

from fasttok.policy.sampling import blocked_inverse_cdf, plain_inverse_cdf, sample_log_weights

_blocked = jax.jit(blocked_inverse_cdf, static_argnums=2)


def _reference(weights: np.ndarray, u: np.ndarray) -> np.ndarray:
    """#{i : cdf[i] < u · total} in float64 over float32 inputs, the target rounded to float32 as the device does."""
    cdf = np.cumsum(weights.astype(np.float64), axis=-1)
    target = (u.astype(np.float32) * cdf[..., -1].astype(np.float32)).astype(np.float64)
    return np.minimum((cdf < target[..., None]).sum(-1), weights.shape[-1] - 1)


def _sparse_weights(rng, shape, zero_frac: float, integer: bool) -> np.ndarray:
    """Weights with zero gaps: single zeros, zero runs longer than a block, and rows whose mass sits in one block."""
    w = rng.integers(1, 100, shape).astype(np.float32) if integer else rng.exponential(1.0, shape).astype(np.float32)
    w[rng.random(shape) < zero_frac] = 0.0
    S = shape[-1]
    rows = w.reshape(-1, S)
    for r in range(0, rows.shape[0], 7):  # a long zero run
        a = rng.integers(0, S)
        rows[r, a : a + rng.integers(1, 3 * 64)] = 0.0
    for r in range(3, rows.shape[0], 11):  # everything in one short stretch
        a = rng.integers(0, S)
        keep = rows[r, a : a + 5].copy()
        rows[r] = 0.0
        rows[r, a : a + 5] = keep
    for r in range(rows.shape[0]):  # every row keeps a positive weight (the decode mask never empties a row)
        if not (rows[r] > 0).any():
            rows[r, rng.integers(0, S)] = 1.0
    return rows.reshape(shape)


@pytest.mark.parametrize("S,block", [(2049, 64), (2049, 128), (64, 64), (65, 64), (1, 64), (300, 32), (2048, 64)])
def test_equals_the_plain_inverse_cdf_when_sums_are_exact(S, block):
    """Integer weights (every partial sum exact in float32, whatever the order): the same id as the reference,
    on zero gaps, long zero runs, rows with all their mass in one place, u up to exactly 1."""
    rng = np.random.default_rng(S + block)
    w = _sparse_weights(rng, (40, 3, S), zero_frac=0.4, integer=True)
    u = (1.0 - rng.random((40, 3))).astype(np.float32)
    u[0] = 1.0  # the top end of (0, 1]
    u[1] = np.float32(1e-7)
    got, total = _blocked(jnp.asarray(w), jnp.asarray(u), block)
    np.testing.assert_array_equal(np.asarray(got), _reference(w, u))
    np.testing.assert_array_equal(np.asarray(total), w.sum(-1))
    # and the one-level sampler the decode loop used before
    np.testing.assert_array_equal(np.asarray(jax.jit(plain_inverse_cdf)(jnp.asarray(w), jnp.asarray(u))),
                                  _reference(w, u))


def test_float_weights_agree_except_at_rounding_ties_and_never_pick_a_zero():
    """Softmax weights of random logits with masked ids: the chosen id always has positive weight, and it is the
    float64 inverse CDF's choice unless the target lies within rounding of the boundary between the two."""
    rng = np.random.default_rng(7)
    S, n = 2049, 4000
    logits = rng.normal(0, 3, (n, S)).astype(np.float32)
    logits[rng.random((n, S)) < 0.6] = -np.inf
    logits[np.arange(n), rng.integers(0, S, n)] = 0.0  # at least one allowed id per row
    shifted = logits - logits.max(-1, keepdims=True)
    u = (1.0 - rng.random(n)).astype(np.float32)
    u[:50] = 1.0
    got, total = jax.jit(sample_log_weights)(jnp.asarray(shifted), jnp.asarray(u))
    got = np.asarray(got)
    w = np.exp(shifted.astype(np.float64))
    assert (w[np.arange(n), got] > 0).all()
    np.testing.assert_allclose(np.asarray(total), w.sum(-1), rtol=1e-5)
    ref = _reference(np.exp(shifted), u)
    cdf = np.cumsum(w, -1)
    for i in np.flatnonzero(got != ref):  # a tie at rounding level: the boundary between the picks is the target
        lo, hi = sorted((got[i], ref[i]))
        gap = np.abs(cdf[i, lo:hi] - u[i] * cdf[i, -1]).min()
        assert gap <= 1e-5 * cdf[i, -1], (i, got[i], ref[i], gap)
    assert (got != ref)[50:].mean() < 1e-3  # away from u = 1 (where the target is the total itself) ties are rare


def test_one_id_support_always_picks_it():
    """Only one positive weight (e.g. the forced terminator): that id, for any u, at any place in the support."""
    S = 2049
    for pos in (0, 1, 63, 64, 1000, 2047, 2048):
        logw = np.full((5, S), -np.inf, np.float32)
        logw[:, pos] = 0.0
        u = np.array([1e-7, 0.25, 0.5, 0.999999, 1.0], np.float32)
        got, total = jax.jit(sample_log_weights)(jnp.asarray(logw), jnp.asarray(u))
        np.testing.assert_array_equal(np.asarray(got), pos)
        np.testing.assert_array_equal(np.asarray(total), 1.0)


def test_log_weights_form_equals_the_weights_form():
    rng = np.random.default_rng(3)
    logw = rng.normal(0, 2, (6, 2, 2049)).astype(np.float32)
    logw[rng.random(logw.shape) < 0.3] = -np.inf
    logw[..., 5] = 0.0
    u = (1.0 - rng.random((6, 2))).astype(np.float32)
    a, ta = jax.jit(sample_log_weights)(jnp.asarray(logw), jnp.asarray(u))
    b, tb = _blocked(jnp.exp(jnp.asarray(logw)), jnp.asarray(u), 64)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_allclose(np.asarray(ta), np.asarray(tb), rtol=1e-6)
