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
    inside = (np.abs(raw[:, :2]) < 1).all(axis=1)
    assert inside.sum() > len(x) // 2
    np.testing.assert_allclose(st.denormalize(y)[inside], x[inside], atol=1e-9)
    # the constant dimension (q01 == q99 == 2): openpi's rule gives exactly -1, the inverse gives 2 back
    assert (y[:, 2] == -1).all() and (st.denormalize(y)[:, 2] == 2.0).all()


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


# ---------------------------------------------------------------- streamed quantiles: exact, bounded


def _hard_columns(rng, n, extreme=True):
    """(n, 6): N(0,1) with one 1e9 outlier, heavy ties, constant, two-valued, tiny-spread ties near 1, t(1)."""
    x = np.empty((n, 6))
    x[:, 0] = rng.standard_normal(n)
    x[rng.integers(n), 0] = 1e9
    x[:, 1] = rng.integers(0, 5, n) * 0.25
    x[:, 2] = 3.5
    x[:, 3] = np.where(rng.random(n) < 0.3, -2.0, 7.0)
    x[:, 4] = 1.0 + rng.integers(0, 3, n) * np.spacing(1.0)
    x[:, 5] = rng.standard_cauchy(n)
    x[:5, 5] = [-1e300, 1e300, 0.0, -0.0, 5e-324] if extreme and n >= 5 else x[:5, 5]
    return x


QS = (0.0, 0.01, 0.1, 0.25, 0.5, 0.9, 0.99, 1.0, 1 / 3)


@pytest.mark.parametrize("gather_limit, bins", [(5000, 1 << 16), (50, 64), (10**9, 1 << 16)])
def test_streamed_quantiles_are_bit_exact(gather_limit, bins):
    from fasttok.normalize import streamed_quantiles

    rng = np.random.default_rng(1)
    eps = [_hard_columns(rng, int(rng.integers(1, 400))) for _ in range(40)]
    allv = np.concatenate(eps)
    got = streamed_quantiles(lambda: iter(eps), len(allv), allv.min(0), allv.max(0), QS, bins,
                             gather_limit=gather_limit)
    for q, g in zip(QS, got):
        want = np.quantile(allv, q, axis=0)
        np.testing.assert_array_equal(g, want, err_msg=f"q={q}")
        assert g.tobytes() == want.tobytes() or np.array_equal(g, want)  # equal incl. -0.0 == 0.0


def test_compute_norm_stats_streamed_is_bit_exact_with_ties_and_outliers():
    rng = np.random.default_rng(2)
    eps = [_hard_columns(rng, int(rng.integers(50, 300)), extreme=False) for _ in range(30)]
    allv = np.concatenate(eps)
    st = compute_norm_stats(eps, in_memory_limit=1000, gather_limit=5000)
    np.testing.assert_array_equal(st.q01, np.quantile(allv, 0.01, axis=0))
    np.testing.assert_array_equal(st.q99, np.quantile(allv, 0.99, axis=0))
    np.testing.assert_array_equal(st.min, allv.min(0))


def test_streamed_quantiles_memory_stays_bounded_with_an_outlier():
    """One 1e9 value puts the whole N(0,1) column into one first-level bin; refining keeps the gather small."""
    from fasttok.normalize import streamed_quantiles

    rng = np.random.default_rng(3)
    eps = [rng.standard_normal((10_000, 2)) for _ in range(100)]  # 2M values, 16 MB
    eps[7][3, 0] = 1e9
    eps[9][5, 1] = -1e9
    allv = np.concatenate(eps)
    info: dict = {}
    got = streamed_quantiles(lambda: iter(eps), len(allv), allv.min(0), allv.max(0), (0.01, 0.99),
                             gather_limit=5000, stats=info)
    np.testing.assert_array_equal(got[0], np.quantile(allv, 0.01, axis=0))
    np.testing.assert_array_equal(got[1], np.quantile(allv, 0.99, axis=0))
    assert info["max_gathered"] <= 5000 and info["passes"] <= 4
    # without the refinement (an unlimited gather) the located bins hold ~the whole column
    unbounded: dict = {}
    streamed_quantiles(lambda: iter(eps), len(allv), allv.min(0), allv.max(0), (0.01, 0.99),
                       gather_limit=10**12, stats=unbounded)
    assert unbounded["max_gathered"] >= len(allv)

    # compute_norm_stats with a small in-memory limit stays bounded too (peak traced memory)
    import tracemalloc

    tracemalloc.start()
    st = compute_norm_stats(eps, in_memory_limit=1000, gather_limit=5000)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    np.testing.assert_array_equal(st.q01, np.quantile(allv, 0.01, axis=0))
    assert peak < 0.25 * allv.nbytes  # gathering one whole column alone would be 0.5 * nbytes


def test_streamed_quantiles_detects_a_source_that_changes():
    from fasttok.normalize import streamed_quantiles

    calls = []

    def factory():
        calls.append(1)
        return iter([np.arange(10.0).reshape(-1, 1)] * (1 if len(calls) > 1 else 2))

    with pytest.raises(InputError, match="same on every pass"):
        streamed_quantiles(factory, 20, np.array([0.0]), np.array([9.0]), (0.5,), gather_limit=1)


def test_private_alias_is_kept():
    from fasttok.normalize import _streamed_quantiles, streamed_quantiles

    assert _streamed_quantiles is streamed_quantiles


# ---------------------------------------------------------------- constant dims: openpi's rule, token for token


def _openpi_quantile(x, q01, q99):
    """openpi's quantile normalization, written out independently, then the clip fasttok adds."""
    return np.clip((x - q01) / (q99 - q01 + 1e-6) * 2.0 - 1.0, -1.0, 1.0)


def _openpi_unnormalize(y, q01, q99):
    return (y + 1.0) / 2.0 * (q99 - q01 + 1e-6) + q01


def test_constant_and_padded_dims_tokenize_as_openpi_does(fast_plus):
    """A chunk with a constant dim, a zero-padded dim and a mostly-constant dim gives the tokens of
    openpi's rule + the reference FAST processor (scipy DCT, np.around, PreTrainedTokenizerFast); decoding
    and openpi's inverse give the same robot-unit actions."""
    from scipy.fft import dct, idct
    from transformers import PreTrainedTokenizerFast

    from fasttok.chunks import episode_windows
    from fasttok.stats import token_stats

    rng = np.random.default_rng(7)
    eps = []
    for _ in range(12):
        t = rng.integers(40, 90)
        a = np.empty((t, 5))
        a[:, 0] = np.cumsum(rng.normal(0, 0.1, t))
        a[:, 1] = 0.3  # constant
        a[:, 2] = 0.0  # zero padding
        a[:, 3] = np.where(rng.random(t) < 0.005, 1.0, -0.5)  # q01 == q99 == -0.5, rare outliers
        a[:, 4] = np.sin(np.arange(t) / 7.0) * 2
        eps.append(a)
    st = compute_norm_stats(eps)
    assert st.q01[1] == st.q99[1] == 0.3 and st.q01[2] == st.q99[2] == 0.0 and st.q01[3] == st.q99[3] == -0.5
    h = 6
    x = np.concatenate([episode_windows(e, h) for e in eps])
    ours = fast_plus.encode(st.normalize(x)[0])

    y_ref = _openpi_quantile(x, st.q01, st.q99)
    assert (y_ref[..., 1] == -1).all() and (y_ref[..., 2] == -1).all()
    ref = PreTrainedTokenizerFast(tokenizer_file=str(fast_plus.path / "tokenizer.json"))
    coef = np.around(dct(y_ref, axis=1, norm="ortho") * fast_plus.scale)
    ref_ids = [ref("".join(map(chr, np.maximum(c.flatten() - fast_plus.min_token, 0).astype(int))))["input_ids"]
               for c in coef]
    assert ours == ref_ids
    # the token-length statistics follow the same pipeline
    res = token_stats(fast_plus, eps, h, norm=st)
    want = np.bincount([len(s) for s in ref_ids])
    assert res.histogram == {int(k): int(v) for k, v in enumerate(want) if v}

    # inverse: decode + fasttok's denormalize == reference decode + openpi's inverse
    back = st.denormalize(fast_plus.decode(ours, horizon=h, action_dim=5).actions)
    ref_back = []
    for seq in ref_ids:
        q = np.array([ord(c) for c in ref.decode(seq, clean_up_tokenization_spaces=False)]) + fast_plus.min_token
        ref_back.append(idct(q.reshape(h, 5) / fast_plus.scale, axis=0, norm="ortho"))
    np.testing.assert_allclose(back, _openpi_unnormalize(np.stack(ref_back), st.q01, st.q99), rtol=0, atol=1e-12)
    # the constant dims come back at their value (to within the quantization of their DC coefficient)
    assert np.abs(back[..., 1] - 0.3).max() < 1e-7 and np.abs(back[..., 2]).max() < 1e-7


def test_zscore_constant_dim_follows_openpi():
    st = compute_norm_stats([np.column_stack([np.arange(10.0), np.full(10, 4.0)])], "zscore")
    y, clipped = st.normalize(np.array([[3.0, 4.0], [3.0, 4.5]]))
    assert y[0, 1] == 0.0 and y[1, 1] == 1.0 and clipped == 1  # (4.5 - 4)/(0 + 1e-6) clipped to 1
    np.testing.assert_array_equal(st.denormalize(np.array([[0.0, 0.0]])), [[st.mean[0], 4.0]])


# ---------------------------------------------------------------- validation on load


def _stats_dict(**over):
    d = {"format": 1, "kind": "fasttok-norm-stats", "mode": "quantile", "names": ["x", "y", "grip"], "count": 10,
         "q01": [-1.0, 0.0, 0.0], "q99": [1.0, 2.0, 0.0], "mean": [0.0, 1.0, 0.0], "std": [0.5, 0.5, 0.0],
         "min": [-2.0, -1.0, 0.0], "max": [2.0, 3.0, 0.0], "source": None}
    d.update(over)
    return d


@pytest.mark.parametrize("over, needles", [
    ({"q99": [1.0, -0.5, 0.0]}, ["q99 < q01", "dimension 1 (y)"]),
    ({"q01": [-1.0, 0.0, float("nan")]}, ["q01 is nan", "dimension 2 (grip)"]),
    ({"std": [0.5, float("inf"), 0.0]}, ["std is inf", "dimension 1"]),
    ({"min": [-2.0, -1.0, 1.0]}, ["max < min", "dimension 2"]),
    ({"std": [0.5, -0.1, 0.0]}, ["std is negative", "dimension 1"]),
    ({"mean": [0.0, 1.0]}, ["'mean' has shape [2]", "3 value(s)"]),
    ({"q01": [], "q99": [], "mean": [], "std": [], "min": [], "max": []}, ["non-empty"]),
    ({"q99": ["a", 1, 2]}, ["'q99' is not a list of numbers"]),
])
def test_impossible_stats_are_refused_naming_file_and_dimension(tmp_path, over, needles):
    path = tmp_path / "norm_stats.json"
    path.write_text(json.dumps(_stats_dict(**over)))
    with pytest.raises(ArtifactError) as err:
        NormStats.load(path)
    msg = str(err.value)
    assert str(path) in msg and all(n in msg for n in needles), msg


def test_a_constant_dim_q01_equal_q99_is_allowed(tmp_path):
    path = tmp_path / "norm_stats.json"
    path.write_text(json.dumps(_stats_dict()))
    st = NormStats.load(path)
    assert st.origin == str(path) and st.q01[2] == st.q99[2]
    assert st.normalize(np.array([[0.0, 1.0, 0.0]]))[0][0, 2] == -1.0


def test_dimension_count_message_names_the_file(tmp_path):
    path = tmp_path / "norm_stats.json"
    path.write_text(json.dumps(_stats_dict()))
    st = NormStats.load(path)
    with pytest.raises(InputError) as err:
        st.check_dim(4, "the actions of x.npz")
    assert str(path) in str(err.value) and "3 dimension(s)" in str(err.value) and "has 4" in str(err.value)
    with pytest.raises(InputError, match=str(path)):
        st.normalize(np.zeros((2, 4)))


def test_streamed_quantile_memory_does_not_grow_with_the_number_of_values():
    """Exact q01/q99 over 4x the values: the passes stream (peak traced memory about the same), still exact."""
    import tracemalloc

    def source(n_eps: int):
        def factory():
            rng = np.random.default_rng(11)
            for _ in range(n_eps):  # generated on the fly: nothing of the source is held between episodes
                yield np.cumsum(rng.standard_normal((4000, 4)), axis=0)
        return factory

    peaks, exact = [], []
    for n_eps in (50, 200):  # 0.8M and 3.2M values
        tracemalloc.start()
        st = compute_norm_stats(source(n_eps), in_memory_limit=1000, gather_limit=20_000)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        allv = np.concatenate(list(source(n_eps)()))
        exact.append(np.array_equal(st.q01, np.quantile(allv, 0.01, axis=0))
                     and np.array_equal(st.q99, np.quantile(allv, 0.99, axis=0)))
    assert exact == [True, True]
    assert peaks[1] < 1.3 * peaks[0] and peaks[1] < 0.25 * (200 * 4000 * 4 * 8)  # 6 MB of 26 MB, at both sizes
