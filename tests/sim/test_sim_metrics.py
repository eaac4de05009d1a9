"""Metrics (Wilson interval, progress rate, means over successes) and the event-triggered perturbation."""

from __future__ import annotations

import numpy as np
import pytest

from fasttok.errors import InputError
from fasttok.sim.metrics import aggregate, episode_row, wilson_interval
from fasttok.sim.perturb import Perturber, PerturbSpec
from fasttok.sim.protocols import EpisodeTrace


def test_wilson_interval_matches_scipy():
    from scipy.stats import binomtest

    for k, n in ((8, 10), (0, 10), (10, 10), (17, 30), (1, 3)):
        ref = binomtest(k, n).proportion_ci(confidence_level=0.9, method="wilson")
        assert wilson_interval(k, n) == pytest.approx((ref.low, ref.high), abs=1e-12)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_progress_rate_and_steps_to_success_count_successes_only():
    win = EpisodeTrace(success=True, steps=100, steps_to_success=100, pauses=4, inferences=10,
                       latencies_ms=[1.0, 3.0], tokens=[10, 12], delays=[2, 2])
    loss = EpisodeTrace(success=False, steps=500, pauses=10, inferences=50, decode_failures=5,
                        latencies_ms=[2.0] * 4, tokens=[11] * 4, delays=[2] * 4)
    rows = [episode_row("t", 0, win, 500, 0.0125), episode_row("t", 1, loss, 500, 0.0125)]
    assert rows[0].progress == pytest.approx(0.8) and rows[1].progress == 0.0
    assert rows[0].time_to_success_s == pytest.approx(1.25)
    a = aggregate(rows)
    assert a["success_rate"] == 0.5 and a["progress_rate"] == pytest.approx(0.4)
    assert a["mean_steps_to_success"] == 100 and a["pauses"] == 7 and a["pauses_total"] == 14
    assert a["decode_failures"] == 5 and a["decode_failure_rate"] == pytest.approx(5 / 60)
    assert a["latency_ms"]["max"] == 3.0 and a["tokens_per_inference"] == pytest.approx(11.0)


def test_perturb_spec_parsing():
    assert PerturbSpec.parse("progress:0.3").fraction == 0.3 and PerturbSpec.parse("lifted").event == "lifted"
    assert PerturbSpec.parse("path").fraction == 0.5 and PerturbSpec.parse("path:0.25").event == "path"
    for bad in ("progress:1.5", "lifted:2", "bump", "progress:x"):
        with pytest.raises(InputError):
            PerturbSpec.parse(bad)


def test_lifted_fires_once_on_pick_place_and_moves_the_goal_away():
    from fasttok.sim.env import SimTask
    from fasttok.sim.experts import Expert

    sim, expert = SimTask("pick-place-v3"), Expert("pick-place-v3")
    sim.reset(2)
    goal0 = sim.goal_pos()
    perturb = Perturber(PerturbSpec.parse("lifted"), sim, seed=2)
    fired = []
    for t in range(200):
        obs, ok = sim.step(expert.act(sim.obs))
        if perturb(t, sim):
            fired.append(t)
            obj = sim.object_pos()
            assert np.linalg.norm(sim.goal_pos()[:2] - obj[:2]) > np.linalg.norm(goal0[:2] - obj[:2])
        if ok:
            break
    sim.close()
    assert len(fired) == 1 and fired[0] > 5
    assert not np.allclose(sim.goal_pos(), goal0) and np.allclose(sim.obs[-3:], sim.goal_pos())


def test_path_event_fires_at_the_share_of_the_experts_path_whatever_the_pace():
    from fasttok.sim.env import SimTask, noop_action
    from fasttok.sim.experts import Expert

    sim, expert = SimTask("push-v3"), Expert("push-v3")
    fired = {}
    for pace in (1, 2):  # the second run holds the no-op every other step: slower, same spatial event
        sim.reset(3)
        perturb = Perturber(PerturbSpec.parse("path:0.5"), sim, seed=3)
        for t in range(400):
            a = expert.act(sim.obs) if t % pace == 0 else noop_action(sim.last_action)
            sim.step(a)
            if perturb(t, sim):
                fired[pace] = (t, sim.object_pos())
                break
    sim.close()
    assert set(fired) == {1, 2} and fired[2][0] > fired[1][0]
    assert np.linalg.norm(fired[1][1] - fired[2][1]) < 0.02  # about the same place on the way
