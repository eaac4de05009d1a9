"""Control-rate detection: snapping, disagreement, gap splits, non-monotonic and duplicate stamps."""

from __future__ import annotations

import numpy as np
import pytest

from fasttok.readers.rate import analyze, choose_stamps, clean_timestamps, estimate_rate, snap_rate, to_seconds


def test_snaps_jittered_80hz():
    rng = np.random.default_rng(0)
    t = np.arange(400) * 0.0125 + rng.uniform(-2e-4, 2e-4, 400)
    est, index = analyze(t)
    assert est.fps == 80.0 and est.snapped
    assert abs(est.median_rate_hz - 80) < 1 and abs(est.count_rate_hz - 80) < 0.5
    assert est.n_gaps == 0 and est.segments == [(0, 400)]
    assert est.warnings == []
    assert len(index) == 400


def test_int_ns_and_float_seconds_agree():
    t_ns = np.arange(100, dtype=np.int64) * 20_000_000 + 1_700_000_000_000_000_000
    a, _ = analyze(t_ns)
    b, _ = analyze(to_seconds(t_ns - t_ns[0]))
    assert a.fps == b.fps == 50.0


def test_unusual_rate_is_not_snapped():
    t = np.arange(200) / 7.3  # 7 Hz is 4 % away: no standard or integer rate within 2 %
    est = estimate_rate(t)
    assert not est.snapped
    assert est.fps == pytest.approx(7.3, rel=1e-4)
    assert "no standard or integer rate" in est.fps_source


def test_snap_rate_tolerance():
    assert snap_rate(100.0 * 1.019) == 100.0
    assert snap_rate(100.0 * 1.03) is None


def test_disagreement_warns():
    # 100 Hz with every third message dropped: the median says 100 Hz, count/span ~75 Hz
    t = np.array([k * 0.01 for k in range(300) if k % 3 != 2])
    est = estimate_rate(t)
    assert est.fps == 100.0
    assert est.count_rate_hz == pytest.approx((len(t) - 1) / (t[-1] - t[0]))
    assert any("disagree" in w for w in est.warnings)


def test_gap_splits_and_gap_factor():
    seg = np.arange(50) * 0.0125
    t = np.concatenate([seg, seg + 2.0 + seg[-1], seg + 4.0 + 2 * seg[-1]])
    est = estimate_rate(t)
    assert est.n_gaps == 2
    assert est.segments == [(0, 50), (50, 100), (100, 150)]
    assert est.fps == 80.0 and est.count_rate_hz == pytest.approx(80.0)
    # a 0.05 s pause (4 periods) is no gap at factor 5, but is one at factor 3
    t2 = np.concatenate([seg, seg + seg[-1] + 0.05])
    assert estimate_rate(t2, gap_factor=5.0).n_gaps == 0
    assert estimate_rate(t2, gap_factor=3.0).n_gaps == 1


def test_nonmonotonic_and_duplicates():
    t = np.array([0.0, 0.1, 0.3, 0.2, 0.4, 0.4, 0.5])
    index, n_dup, n_nonmono = clean_timestamps(t)
    assert n_nonmono == 1 and n_dup == 1
    assert index.tolist() == [0, 1, 3, 2, 4, 6]
    est, _ = analyze(t)
    assert est.fps == 10.0
    assert est.n_duplicates == 1 and est.n_nonmonotonic == 1
    assert any("non-monotonic" in w for w in est.warnings)
    assert any("duplicate" in w for w in est.warnings)


def test_choose_stamps_prefers_monotonic_headers():
    log = np.arange(10, dtype=np.int64) * 1000 + 5
    header = np.arange(10, dtype=np.int64) * 1000 + 1
    s, label, w = choose_stamps(header, log)
    assert label == "header stamps" and (s == header).all() and not w
    bad = header.copy()
    bad[3], bad[4] = bad[4], bad[3]
    s, label, w = choose_stamps(bad, log)
    assert label == "log time" and w
    s, label, w = choose_stamps(np.zeros(10, dtype=np.int64), log)
    assert label == "log time" and not w
    s, label, _ = choose_stamps(None, log)
    assert label == "log time"


def test_too_few_stamps():
    est = estimate_rate(np.array([1.0]))
    assert est.fps is None and est.warnings
    assert estimate_rate(np.array([])).segments == []


def test_to_dict_is_json_ready():
    import json

    est, _ = analyze(np.arange(10) * 0.1)
    json.dumps(est.to_dict())


@pytest.mark.parametrize("rate,expected", [(90.0, 90.0), (300.0, 300.0), (1000 / 3, 333.0), (33.3, 33.0)])
def test_off_list_rates_snap_to_the_nearest_integer_and_say_so(rate, expected):
    rng = np.random.default_rng(0)
    t = np.arange(400) / rate + rng.uniform(-2e-5, 2e-5, 400) / rate
    est = estimate_rate(t)
    assert est.fps == expected and est.snapped and est.snapped_to == "integer"
    assert "nearest integer" in est.fps_source
    assert any(f"nearest integer rate, {expected:g} Hz" in w for w in est.warnings)


def test_a_rate_far_from_any_integer_is_not_snapped():
    est = estimate_rate(np.arange(200) / 7.3)
    assert not est.snapped and est.snapped_to is None and est.fps == pytest.approx(7.3, rel=1e-4)


def test_standard_rates_snap_without_a_warning():
    est = estimate_rate(np.arange(200) / 50.2)
    assert est.fps == 50.0 and est.snapped_to == "standard" and not est.warnings
