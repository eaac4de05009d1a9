"""Horizon strings: units, case, spaces, integer steps and helpful errors."""

import pytest

from fasttok.errors import HorizonError
from fasttok.horizon import horizon_steps, parse_horizon, parse_horizon_list


@pytest.mark.parametrize(
    "text,fps,steps",
    [
        ("400ms", 15, 6), ("400MS", 15, 6), ("400 ms", 15, 6), ("0.4s", 15, 6), ("0.4 S", 10, 4),
        ("6steps", None, 6), ("6step", None, 6), ("6 Steps", None, 6), ("6", None, 6), (6, None, 6),
        ("1s", 80, 80), ("0.1s", 80, 8), ("1000ms", 15, 15), ("2.5s", 2, 5),
    ],
)
def test_parse_ok(text, fps, steps):
    assert horizon_steps(text, fps) == steps


def test_float_tolerance_accepts_rounding_noise():
    # 0.1 s × 30 Hz = 3.0000000000000004 steps
    assert horizon_steps("0.1s", 30) == 3


def test_not_whole_steps_names_both_neighbours():
    with pytest.raises(HorizonError) as exc:
        horizon_steps("400ms", 16)
    assert str(exc.value) == "400ms at 16 Hz = 6.4 steps; use 6steps (375 ms) or 7steps (437.5 ms)"


@pytest.mark.parametrize("text", ["0.4", "1.5", "abc", "", "6 stepz", "-3", "0", "0ms", "1.5steps"])
def test_bad_strings(text):
    with pytest.raises(HorizonError):
        horizon_steps(text, 15)


def test_seconds_need_fps():
    with pytest.raises(HorizonError, match="--fps"):
        horizon_steps("400ms", None)


def test_list():
    hs = parse_horizon_list("200ms, 400ms,1s")
    assert [h.to_steps(10) for h in hs] == [2, 4, 10]
    assert parse_horizon("6steps").describe(15) == "6 steps (400 ms at 15 Hz)"
