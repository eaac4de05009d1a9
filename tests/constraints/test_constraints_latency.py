"""Choosing B from a latency profile: the strict deadline, the running maximum, refusals."""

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


def test_delay_is_floor_plus_one_and_the_boundary_is_late():
    # 400 ms at 15 Hz = 6 periods; a chunk taking 6.5 periods is usable after 7 ticks (late), floor would say 6
    assert delay_steps(0.4 + 0.5 / 15, 1 / 15) == 7
    assert delay_steps(5.5 / 15, 1 / 15) == 6  # arrives within the 6th period: usable at tick t+6, in time
    # exactly on the deadline (and float noise a hair below it) is late: the tick pops before the append lands
    assert delay_steps(6 * 0.0667, 0.0667) == 7
    assert delay_steps(0.4002 - 1e-15, 0.0667) == 7
    assert delay_steps(0.40019, 0.0667) == 6


def test_exact_boundary_is_late_and_the_message_shows_why():
    # 200 Hz, m = 5: deadline 25 ms; 24.9999 ms is in time, 25.0000 ms is not
    prof = LatencyProfile({1: 20.0, 2: 24.9999, 3: 25.0, 4: 25.0001})
    choice = choose_B(prof, 0.005, 0.0, 5)
    assert choice.B == 2 and [r.in_time for r in choice.rows] == [True, True, False, False]
    chain = "\n".join(choice.chain())
    assert "24.9999 ms < 25.0000 ms" in chain
    assert "B = 3 would not be in time: 25 ms + eps = 25.0000 ms, not < 25.0000 ms" in chain
    assert "delta_B + eps < m*dt, strictly" in chain
    # the same boundary reached through eps and through a period that is not exact in binary
    assert choose_B(LatencyProfile({1: 10.0, 2: 16.0}), 0.005, 0.009, 5).B == 1  # 16 + 9 = 25
    assert choose_B(LatencyProfile({1: 300.0, 2: 391.2}), 0.0667, 0.009, 6).B == 1  # 400.2 vs 6 × 66.7
    # within the tolerance below the deadline: late, and the message says so with the digits that differ
    with pytest.raises(InputError) as err:
        choose_B(LatencyProfile({1: 25.0 - 1e-11}), 0.005, 0.0, 5)
    assert "24.99999999999 ms" in str(err.value) and "25.00000000000 ms" in str(err.value)
    assert "tolerance" in str(err.value)


def test_choose_B_picks_largest_in_time_with_running_max():
    prof = LatencyProfile({1: 100.0, 2: 150.0, 3: 330.0, 4: 300.0, 5: 380.0, 6: 390.0, 7: 395.0})
    # m = 6 at 66.7 ms: deadline 400.2 ms; eps 9 ms → need worst ≤ 391.2 ms
    choice = choose_B(prof, 0.0667, 0.009, 6)
    assert choice.B == 6
    row4 = next(r for r in choice.rows if r.tokens == 4)
    assert row4.worst_ms == 330.0  # the running maximum, not the lower 300 ms
    chain = "\n".join(choice.chain())
    assert "B = 7 would not be in time" in chain and "404.0000 ms, not < 400.2000 ms" in chain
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
