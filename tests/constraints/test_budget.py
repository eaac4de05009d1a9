"""build-dp's (m, d, B) and control period: BudgetRequest's checks and resolve_budget's precedence."""

from __future__ import annotations

import numpy as np
import pytest

from fasttok.constraints import BudgetRequest, resolve_budget
from fasttok.constraints.coverage import CoverageReport
from fasttok.constraints.latency import LatencyProfile
from fasttok.errors import InputError
from fasttok.lengths import LengthHistogram


@pytest.fixture(scope="module")
def tok15(fast_plus):
    """FAST+ re-horizoned to 6 steps, 7 dims, recorded at 15 Hz."""
    return fast_plus.with_config(time_horizon=6, action_dim=7, fasttok={"fps": 15.0})


def _report(counts: list[int], m: int = 6, d: int = 7) -> CoverageReport:
    hist = LengthHistogram(np.array(counts))
    return CoverageReport(n_chunks=hist.n_chunks, horizon_steps=m, action_dim=d, histogram=hist)


@pytest.mark.parametrize("kwargs, words", [
    ({}, "exactly one of --B, --auto-B, --latency-profile"),
    ({"B": 20, "auto_B": 0.99, "has_coverage": True}, "(got --B, --auto-B)"),
    ({"auto_B": 1.5, "has_coverage": True}, "--auto-B is a share of chunks in (0, 1], got 1.5"),
    ({"auto_B": 0.99}, "--auto-B needs --coverage SOURCE"),
    ({"B": 0}, "--B must be positive, got 0"),
    ({"B": 20, "steps": 0}, "--steps must be positive, got 0"),
    ({"B": 20, "action_dim": -1}, "--action-dim must be positive, got -1"),
])
def test_request_is_checked_when_made(kwargs, words):
    with pytest.raises(InputError) as exc:
        BudgetRequest(**kwargs)
    assert words in str(exc.value)


def test_chunk_length_steps_then_horizon_then_tokenizer(fast_plus, tok15):
    assert resolve_budget(BudgetRequest(B=20, steps=8), tok15).m == 8
    spec = resolve_budget(BudgetRequest(B=20, horizon="400ms"), fast_plus, source_fps=15.0, source_dim=7)
    assert (spec.m, spec.horizon_text) == (6, "400ms")
    spec = resolve_budget(BudgetRequest(B=20, horizon="400ms", fps=50.0), fast_plus, source_fps=15.0, source_dim=7)
    assert spec.m == 20  # --fps overrides the source's rate
    spec = resolve_budget(BudgetRequest(B=20), tok15)
    assert (spec.m, spec.horizon_text) == (6, "6steps")
    spec = resolve_budget(BudgetRequest(B=20, steps=6, horizon="400ms", fps=15.0, action_dim=7), fast_plus)
    assert (spec.m, spec.horizon_text) == (6, "400ms")
    with pytest.raises(InputError, match="--steps 5 and --horizon 400ms .6 steps. disagree"):
        resolve_budget(BudgetRequest(B=20, steps=5, horizon="400ms", fps=15.0, action_dim=7), fast_plus)
    with pytest.raises(InputError, match="the chunk length is unknown"):
        resolve_budget(BudgetRequest(B=20, action_dim=7), fast_plus)


def test_tokenizer_horizon_at_another_rate_warns(tok15):
    warnings: list[str] = []
    spec = resolve_budget(BudgetRequest(B=20), tok15, source_fps=80.0, on_warning=warnings.append)
    assert spec.m == 6 and len(warnings) == 1 and "set at 15 Hz (400 ms)" in warnings[0] and "80 Hz" in warnings[0]
    warnings.clear()
    resolve_budget(BudgetRequest(B=20), tok15, source_fps=15.0, on_warning=warnings.append)
    assert warnings == []


def test_action_dim_flag_then_tokenizer_then_source(fast_plus, tok15):
    assert resolve_budget(BudgetRequest(B=20, action_dim=3), tok15, source_dim=5).d == 3
    assert resolve_budget(BudgetRequest(B=20), tok15, source_dim=5).d == 7
    assert resolve_budget(BudgetRequest(B=20, steps=6), fast_plus, source_dim=5).d == 5
    with pytest.raises(InputError, match="the action dimension is unknown"):
        resolve_budget(BudgetRequest(B=20, steps=6), fast_plus)


def test_auto_B_measures_at_the_resolved_shape(tok15):
    seen = []

    def measure(m, d):
        seen.append((m, d))
        return _report([0, 0, 0, 50, 49, 0, 1])  # 100 chunks: 3, 4 or 6 tokens

    spec = resolve_budget(BudgetRequest(auto_B=0.99, has_coverage=True), tok15, measure=measure)
    assert seen == [(6, 7)]
    assert (spec.B, spec.B_source) == (4, "--auto-B 0.99")
    assert spec.manifest_extra == {"B_source": "--auto-B 0.99"}
    assert spec.coverage_warning() is None  # auto-B chose the B: no second-guessing
    given = resolve_budget(BudgetRequest(B=3, has_coverage=True), tok15, measure=measure)
    assert given.B_source == "--B" and "the given B = 3 covers only 50.00%" in given.coverage_warning()
    assert "4 tokens would cover 99 %" in given.coverage_warning()


def test_control_period_precedence(fast_plus, tok15, tmp_path):
    path = tmp_path / "lat.json"
    LatencyProfile({1: 10.0, 5: 50.0, 10: 130.0, 20: 390.0}, device="cpu").save(path)
    infos: list[str] = []
    # --control-period first: 6 × 40 ms = 240 ms, so 10 tokens (130 ms) fit and 20 (390 ms) do not
    spec = resolve_budget(BudgetRequest(latency_profile=path, control_period="40ms", fps=15.0), tok15)
    assert spec.B == 10 and spec.latency.period_s == pytest.approx(0.04)
    # then 1/rate (--fps, else the source's): 6 × 1/100 Hz = 60 ms, so 5 tokens
    spec = resolve_budget(BudgetRequest(latency_profile=path), tok15, source_fps=100.0)
    assert spec.B == 5 and spec.latency.period_s == pytest.approx(0.01)
    # then the tokenizer's recorded rate, said on the info channel: 6 × 1/15 Hz = 400 ms, so 20 tokens
    spec = resolve_budget(BudgetRequest(latency_profile=path), tok15, on_info=infos.append)
    assert spec.B == 20 and infos == ["control period 1/15 Hz, the rate recorded in the tokenizer"]
    assert spec.B_source == "--latency-profile lat.json"
    assert spec.manifest_extra["B_source"] == spec.B_source
    assert spec.manifest_extra["latency"]["profile"] == str(path) and spec.manifest_extra["latency"]["device"] == "cpu"
    # the external latency counts: 390 ms + 15 ms of ε misses the 400 ms deadline, 130 + 15 ms does not
    assert resolve_budget(BudgetRequest(latency_profile=path, external_latency="15ms"), tok15).B == 10
    with pytest.raises(InputError, match="--latency-profile needs the control period"):
        resolve_budget(BudgetRequest(latency_profile=path, steps=6, action_dim=7), fast_plus)
