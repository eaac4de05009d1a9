"""The one rule for choosing normalization stats (stats, re-horizon, coverage, train) and the length histogram."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import LEROBOT_V3

from fasttok.errors import InputError
from fasttok.lengths import LengthHistogram
from fasttok.normalize import compute_norm_stats
from fasttok.normchoice import check_norm_spec, norm_stats_from_spec, resolve_norm_stats
from fasttok.readers import open_source


@pytest.fixture()
def eps7(episodes_npz):
    path, _ = episodes_npz
    return open_source(path)


def test_given_stats_win_over_the_tokenizers(eps7, tmp_path):
    other = compute_norm_stats([np.arange(14.0).reshape(2, 7) * 3])
    given = compute_norm_stats(eps7)
    given.save(tmp_path / "ns.json")
    stats = norm_stats_from_spec(str(tmp_path / "ns.json"))
    choice = resolve_norm_stats(stats, episodes=eps7, tokenizer_stats=other)
    assert choice.kind == "file" and choice.text == str(tmp_path / "ns.json")
    np.testing.assert_array_equal(choice.stats.q01, given.q01)
    assert norm_stats_from_spec("auto") is None and norm_stats_from_spec("source") is None


def test_auto_is_the_tokenizers_stats_else_the_source(eps7):
    tok_stats = compute_norm_stats([np.arange(14.0).reshape(2, 7) * 3])
    choice = resolve_norm_stats("auto", episodes=eps7, tokenizer_stats=tok_stats)
    assert choice.kind == "tokenizer" and choice.stats is tok_stats and choice.text == "the tokenizer's norm_stats.json"
    choice = resolve_norm_stats("auto", episodes=eps7)
    assert choice.kind == "source" and choice.text == "quantile q01/q99 computed exactly from the source"
    np.testing.assert_array_equal(choice.stats.q99, compute_norm_stats(eps7).q99)
    assert choice.stats.names == eps7.dim_names and choice.stats.source == eps7.source
    # "source" beats the tokenizer's stats when asked for
    assert resolve_norm_stats("source", episodes=eps7, tokenizer_stats=tok_stats).kind == "source"


def test_source_stats_fit_on_the_given_episodes_in_the_given_mode(eps7):
    train, _held_out = eps7.split(0.25, seed=0)
    choice = resolve_norm_stats("source", episodes=eps7, fit_on=train, mode="zscore")
    want = compute_norm_stats(train, "zscore")
    assert choice.stats.mode == "zscore"
    np.testing.assert_array_equal(choice.stats.mean, want.mean)
    assert not np.array_equal(choice.stats.mean, compute_norm_stats(eps7, "zscore").mean)


def test_tokenizer_without_stats_and_unknown_keywords_are_refused_before_any_data():
    with pytest.raises(InputError, match="--norm-stats tokenizer: my-tok has no norm_stats.json"):
        check_norm_spec("tokenizer", None, "my-tok")
    with pytest.raises(InputError, match="neither auto/tokenizer/source/dataset nor a file"):
        check_norm_spec("quantiles", None)
    check_norm_spec("auto", None)  # falls back to the source
    with pytest.raises(InputError, match="neither auto/tokenizer/source/dataset nor a stats file"):
        norm_stats_from_spec("no/such/file.json")


def test_stats_of_another_dimension_name_the_file(eps7):
    three = compute_norm_stats([np.arange(9.0).reshape(3, 3)])
    three.origin = "three.json"
    with pytest.raises(InputError, match=r"three.json has 3 dimension\(s\) but the actions of .* has 7"):
        resolve_norm_stats(three, episodes=eps7)
    with pytest.raises(InputError, match="three.json has 3"):
        resolve_norm_stats("tokenizer", episodes=eps7, tokenizer_stats=three)


def test_dataset_stats_come_from_the_lerobot_meta(eps7):
    ds = open_source(LEROBOT_V3)
    choice = resolve_norm_stats("dataset", episodes=ds)
    assert choice.kind == "dataset" and choice.text == "the dataset's meta/stats.json q01/q99"
    assert choice.stats.dim == ds.action_dim and "meta/stats.json" in choice.stats.origin
    with pytest.raises(InputError, match="needs a LeRobot dataset with meta/stats.json"):
        resolve_norm_stats("dataset", episodes=eps7)


def test_length_histogram_rules_match_numpy_inverted_cdf():
    rng = np.random.default_rng(0)
    lengths = rng.integers(3, 40, size=997)
    hist = LengthHistogram()
    hist.add(lengths[:500])
    hist.add(lengths[500:])
    assert hist == {int(k): int(v) for k, v in zip(*np.unique(lengths, return_counts=True))}
    assert hist.n_chunks == 997 and len(hist) == np.unique(lengths).size
    for p in (0.5, 0.9, 0.95, 0.99, 1.0):
        assert hist.smallest_B(p) == int(np.quantile(lengths, p, method="inverted_cdf"))
    for B in (2, 10, 39, 40):
        assert hist.share_within(B) == pytest.approx(np.mean(lengths <= B))
    summary, suggested = hist.summary((0.95, 0.99, 1.0))
    assert summary["p99"] == suggested["0.99"] and summary["max"] == suggested["1.0"] == int(lengths.max())
    assert summary["mean"] == pytest.approx(lengths.mean()) and summary["std"] == pytest.approx(lengths.std())
    empty = LengthHistogram()
    assert np.isnan(empty.share_within(5)) and empty.summary((0.99,))[1] == {"0.99": None}
    with pytest.raises(InputError, match="no chunks to measure coverage on"):
        empty.smallest_B(0.99)
