"""coef_range(H) without max_token: |q| ≤ round(scale·√H), tight, and every real encoding stays admitted."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.fft
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from fasttok.constraints import build_tables
from fasttok.tokenizer import FastTokenizer, codes_to_strings, coef_bound

HORIZONS = list(range(1, 65)) + [100, 128, 200, 256]


def _adversarial(h: int) -> np.ndarray:
    """(2H, H, 1): for each frequency k the ±1 input that maximizes coefficient k, and its negation."""
    basis = scipy.fft.dct(np.eye(h), axis=0, norm="ortho")  # row k = DCT-II basis vector k
    signs = np.where(basis >= 0, 1.0, -1.0)
    return np.concatenate([signs, -signs])[:, :, None]


def test_dct_rows_have_l1_norm_at_most_sqrt_h():
    for h in HORIZONS:
        l1 = np.abs(scipy.fft.dct(np.eye(h), axis=0, norm="ortho")).sum(axis=1)
        assert l1.max() <= math.sqrt(h) * (1 + 1e-12)
        assert l1[0] == pytest.approx(math.sqrt(h))  # reached by the constant row


@pytest.mark.parametrize("scale", [0.5, 1.0, 2.5, 10.0, 17.3])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_bound_is_reached_and_never_exceeded_at_many_horizons(fast_plus, scale, dtype):
    tok = fast_plus.with_config(scale=scale)
    for h in HORIZONS:
        lo, hi = tok.coef_range(h)
        bound = coef_bound(scale, h)
        assert (lo, hi) == (max(tok.min_token, -bound), bound)
        q = tok.quantize(_adversarial(h).astype(dtype))
        assert q.max() <= hi and q.min() >= lo, (h, q.max(), hi)
        # tight: the ±1 input reaches the bound (one less only where scale·√H sits on a .5 tie)
        x = scale * math.sqrt(h)
        tie = abs(x - math.floor(x) - 0.5) < 1e-4
        assert bound - int(q.max()) <= (1 if tie else 0), (h, int(q.max()), bound)
        assert int(q.min()) == -int(q.max())


def test_ties_at_one_half_are_inside():
    # scale·√H exactly k + ½: np.around rounds half to even, float error may round up: both inside
    assert coef_bound(2.5, 1) == 3 and coef_bound(0.5, 1) == 1 and coef_bound(1.5, 1) == 2
    assert coef_bound(10.0, 6) == 24 and coef_bound(10.0, 50) == 71  # 24.49, 70.71


@settings(max_examples=200, deadline=None)
@given(
    st.tuples(st.integers(1, 6), st.integers(1, 64), st.integers(1, 4)).flatmap(
        lambda shape: arrays(
            np.float64, shape, elements=st.one_of(st.sampled_from([-1.0, 1.0]), st.floats(-1, 1))
        )
    ),
    st.floats(0.1, 40.0),
)
def test_nothing_outside_the_bound_is_reachable(x, scale):
    tok = FastTokenizer.load("fast-plus").with_config(scale=scale)
    h = x.shape[1]
    q = tok.quantize(x)
    assert np.abs(q).max() <= coef_bound(scale, h)
    lo, hi = tok.coef_range(h)
    assert q.max() <= hi and (q.min() >= lo or lo == tok.min_token)


@pytest.mark.parametrize("h,d", [(1, 3), (2, 2), (3, 2), (5, 2), (8, 2), (13, 1), (16, 2)])
def test_exact_automaton_admits_the_adversarial_encodings(fast_plus, h, d):
    """FAST+ (no max_token): the extreme ±1 chunks encode, decode and are admitted by the exact mask."""
    rng = np.random.default_rng(h)
    adv = np.repeat(_adversarial(h), d, axis=2)
    adv[:, :, 1:] *= rng.choice([-1.0, 1.0], size=(adv.shape[0], 1, d - 1))  # mix the dims' signs
    enc, report = fast_plus.encode_with_report(adv)
    assert report.clamped == 0
    assert fast_plus.decode(enc, horizon=h, action_dim=d).valid.all()
    B = max(len(s) for s in enc)
    tables = build_tables(fast_plus, B=B, horizon_steps=h, action_dim=d)
    assert tables.admits(enc).all()
    # one past the bound is refused by both the decoder and the mask
    lo, hi = fast_plus.coef_range(h)
    codes = np.full((1, h * d), -fast_plus.min_token)  # all-zero coefficients
    codes[0, 0] = hi + 1 - fast_plus.min_token
    beyond = fast_plus.encode_strings(codes_to_strings(codes))
    assert not fast_plus.decode(beyond, horizon=h, action_dim=d).valid.any()
    wide = build_tables(fast_plus, B=max(B, len(beyond[0])), horizon_steps=h, action_dim=d)
    assert not wide.admits(beyond).any()
