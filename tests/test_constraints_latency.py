"""Choosing B from a latency profile: the ceil rule, the running maximum, refusals."""

from __future__ import annotations

import json

import pytest

from fasttok.constraints.latency import LatencyProfile, choose_B, delay_steps, parse_duration
from fasttok.errors import ArtifactError, FasttokError, InputError


def test_parse_duration():
    assert parse_duration("66.7ms") == pytest.approx(0.0667)
    assert parse_duration("0.5s") == 0.5
    assert parse_duration("250us") == pytest.approx(0.00025)
    for bad in ("66.7", "fast", "-3ms"):
        with pytest.raises(InputError):
            parse_duration(bad)


def test_ceil_rule_is_stricter_than_the_papers_floor():
    # 400 ms at 15 Hz = 6 periods; a chunk taking 6.5 periods is late under ceil, in time under floor
    assert delay_steps(0.4 + 0.5 / 15, 1 / 15) == 7
    assert delay_steps(6 * 0.0667, 0.0667) == 6  # float noise on an exact multiple is not rounded up


def test_choose_B_picks_largest_in_time_with_running_max():
    prof = LatencyProfile({1: 100.0, 2: 150.0, 3: 330.0, 4: 300.0, 5: 380.0, 6: 390.0, 7: 395.0})
    # m = 6 at 66.7 ms: deadline 400.2 ms; eps 9 ms → need worst ≤ 391.2 ms
    choice = choose_B(prof, 0.0667, 0.009, 6)
    assert choice.B == 6
    row4 = next(r for r in choice.rows if r.tokens == 4)
    assert row4.worst_ms == 330.0  # the running maximum, not the lower 300 ms
    chain = "\n".join(choice.chain())
    assert "ceil" in chain and "B = 7 would not be in time" in chain and "400.2" in chain
    # the paper's floor rule would have taken B = 7: floor((395 + 9)/66.7) = 6 ≤ 6
    assert int((395 + 9) / 66.7) == 6


def test_choose_B_refuses_when_nothing_fits():
    with pytest.raises(InputError, match="no token budget"):
        choose_B(LatencyProfile({1: 500.0}), 0.0667, 0.0, 6)


def test_profile_file_roundtrip_and_refusals(tmp_path):
    p = tmp_path / "lat.json"
    LatencyProfile({1: 10.0, 2: 12.5}, device="cpu").save(p)
    loaded = LatencyProfile.load(p)
    assert loaded.latency_ms == {1: 10.0, 2: 12.5} and loaded.device == "cpu"
    d = json.loads(p.read_text())
    assert d["kind"] == "fasttok-latency-profile" and d["unit"] == "ms"
    for broken in ({**d, "format": 2}, {**d, "latency_ms": {}}, {**d, "latency_ms": {"0": 1}}, {**d, "kind": "x"}):
        p.write_text(json.dumps(broken))
        with pytest.raises(ArtifactError):
            LatencyProfile.load(p)
    p.write_text("{not json")
    with pytest.raises(FasttokError):
        LatencyProfile.load(p)
