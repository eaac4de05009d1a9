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


@pytest.mark.parametrize("text,fps,warns", [
    ("400", 50, True), ("101", 50, True), ("100", 50, False), ("400", 400, False),
    ("400steps", 50, False), ("400ms", 50, False), ("400", None, False),
])
def test_a_long_bare_integer_asks_whether_ms_were_meant(text, fps, warns):
    note = parse_horizon(text).bare_steps_warning(fps)
    assert (note is not None) == warns
    if text == "400" and fps == 50:
        assert note.startswith("400 steps = 8 s at 50 Hz; did you mean 400ms?")
    if text.isdigit():
        assert parse_horizon(text).to_steps(fps) == int(text)  # still steps


def test_the_cli_warns_on_a_long_bare_horizon_and_keeps_steps(run_cli, tmp_path):
    code, _, err = run_cli("re-horizon", "fast-plus", "--horizon", "400", "--fps", "50", "--action-dim", "2",
                           "-o", tmp_path / "t")
    assert code == 0 and "400 steps = 8 s at 50 Hz; did you mean 400ms?" in err
    from fasttok.tokenizer import FastTokenizer

    assert FastTokenizer.load(tmp_path / "t").time_horizon == 400
    code, _, err = run_cli("re-horizon", "fast-plus", "--horizon", "20", "--fps", "50", "--action-dim", "2",
                           "-o", tmp_path / "u")
    assert code == 0 and "did you mean" not in err


def test_400ms_works_on_a_90_hz_log(run_cli, tmp_path):
    import json

    import numpy as np

    from fasttok.testing.mcap_writer import write_mcap_json
    from fasttok.testing.rosbag_writer import LogMessage

    rng = np.random.default_rng(0)
    t0, period = 1_700_000_000_000_000_000, 1e9 / 90
    msgs = []
    for k in range(300):
        stamp = int(t0 + k * period + rng.uniform(-2e4, 2e4))
        header = {"stamp": {"sec": stamp // 1_000_000_000, "nanosec": stamp % 1_000_000_000}, "frame_id": "base"}
        msgs.append(LogMessage("/robot/cmd", "fasttok_msgs/msg/EefDelta", stamp + 1_000_000,
                               {"header": header, "delta": rng.uniform(-1, 1, 3), "gripper": 0.0}))
    path = write_mcap_json(tmp_path / "arm90.mcap", msgs)
    code, out, err = run_cli("stats", path, "--horizon", "400ms", "--json")
    assert code == 0, err
    result = json.loads(out)["results"][0]
    assert result["fps"] == 90 and result["horizon_steps"] == 36
    assert "nearest integer rate, 90 Hz" in err
