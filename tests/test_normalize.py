"""Normalization: exact quantiles (in memory and streamed), clipping counts, inverse, constants, schema."""

import json

import numpy as np
import pytest

from fasttok.errors import ArtifactError, InputError
from fasttok.normalize import NormStats, compute_norm_stats


@pytest.fixture()
def episodes():
    rng = np.random.default_rng(0)
    return [rng.standard_t(3, size=(rng.integers(20, 300), 3)) * [1.0, 4.0, 0.0] + [0, 1, 2] for _ in range(60)]


def test_quantiles_are_exact_and_streaming_agrees(episodes):
    allv = np.concatenate(episodes)
    a = compute_norm_stats(episodes)
    b = compute_norm_stats(episodes, in_memory_limit=100)  # forces the three-pass streamed path
    np.testing.assert_array_equal(a.q01, np.quantile(allv, 0.01, axis=0))
    np.testing.assert_allclose(b.q01, a.q01, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.q99, a.q99, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.mean, allv.mean(0))
    np.testing.assert_allclose(a.std, allv.std(0))
    assert a.count == len(allv)


def test_normalize_clips_counts_and_inverts(episodes):
    st = compute_norm_stats(episodes)
    x = np.concatenate(episodes)
    y, clipped = st.normalize(x)
    assert y.min() >= -1 and y.max() <= 1
    raw = 2 * (x - st.q01) / (st.q99 - st.q01 + 1e-6) - 1
    assert clipped == int(((raw[:, :2] < -1) | (raw[:, :2] > 1)).sum())
    inside = (np.abs(raw) < 1).all(axis=1)
    np.testing.assert_allclose(st.denormalize(y)[inside], x[inside], atol=1e-9)
    # the constant dimension maps to 0 and back to its value
    assert (y[:, 2] == 0).all() and np.allclose(st.denormalize(y)[:, 2], 2.0)


def test_zscore_mode(episodes):
    st = compute_norm_stats(episodes, "zscore")
    y, _ = st.normalize(episodes[0])
    assert st.mode == "zscore" and np.abs(y).max() <= 1


def test_roundtrip_json_and_schema(tmp_path, episodes):
    st = compute_norm_stats(episodes, names=["a", "b", "c"], source="x")
    st.save(tmp_path / "n.json")
    d = json.loads((tmp_path / "n.json").read_text())
    assert d["format"] == 1 and d["kind"] == "fasttok-norm-stats" and d["names"] == ["a", "b", "c"]
    back = NormStats.load(tmp_path / "n.json")
    np.testing.assert_array_equal(back.q99, st.q99)
    d["format"] = 99
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(ArtifactError, match="format"):
        NormStats.load(tmp_path / "bad.json")


def test_dimension_mismatch_and_empty(episodes):
    st = compute_norm_stats(episodes)
    with pytest.raises(InputError, match="dims"):
        st.normalize(np.zeros((4, 5)))
    with pytest.raises(InputError):
        compute_norm_stats([np.full((5, 2), np.nan)])


def test_nan_rows_are_ignored_by_stats(episodes):
    with_nan = [e.copy() for e in episodes]
    with_nan[0][3, 1] = np.nan
    a = compute_norm_stats(with_nan)
    assert np.isfinite(a.q01).all() and a.count == sum(len(e) for e in episodes) - 1
