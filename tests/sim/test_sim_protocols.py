"""Protocols on a fake clock with a deterministic fake planner: queue contents step by step."""

from __future__ import annotations

import numpy as np
import pytest
from sim_helpers import NOOP, FakePlanner, FakeSim

from fasttok.errors import InputError
from fasttok.sim.protocols import DelayModel, ProtocolConfig, run_episode

W = NOOP  # a no-op step (initial wait or pause)


def run(protocol, m, d, steps, *, s=None, first=None, latencies=(0.0,), valid=None, delay=None, success_at=None):
    sim = FakeSim(steps, success_at)
    planner = FakePlanner(m, first_steps=first, latencies_ms=latencies, valid=valid)
    queues = []
    cfg = ProtocolConfig(protocol, s, delay or DelayModel(fixed_steps=d))
    tr = run_episode(sim, planner, "task", cfg, on_step=lambda i: queues.append([(int(r[0]) - 1, int(r[1])) for r in i.queue]))
    return sim.executed, tr, planner.calls, queues


def test_sync_holds_for_the_delay_then_executes_s_open_loop():
    ex, tr, calls, queues = run("sync", 3, 2, 12, first=3)
    assert ex == [W, W, (0, 0), (0, 1), (0, 2), W, W, (1, 0), (1, 1), (1, 2), W, W]
    assert (tr.initial_wait_steps, tr.pauses, tr.underruns, tr.inferences) == (2, 4, 0, 3)
    assert [c[0] for c in calls] == [0, 5, 10]  # each observes when the queue ran out
    assert all(c[1] is None for c in calls)
    assert queues[2] == [(0, 1), (0, 2)] and queues[4] == []
    assert tr.arrivals == [2, 7]


def test_sync_executes_only_s_of_a_longer_chunk_and_no_pause_at_delay_zero():
    ex, tr, _, _ = run("sync", 4, 0, 6, s=2, first=8)
    assert ex == [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1)]
    assert (tr.initial_wait_steps, tr.pauses, tr.inferences) == (0, 0, 3)


def test_realfast_prefix_truncation_and_appends_step_by_step():
    ex, tr, calls, queues = run("realfast", 3, 2, 10)
    assert ex == [W, W, (0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (2, 0), (2, 1), (3, 0)]
    # the first inference has no prefix; each later one gets the queue's first m actions
    assert calls[0] == (0, None)
    assert calls[1] == (2, [(0, 0), (0, 1), (0, 2)])
    assert calls[2] == (4, [(0, 2), (1, 0), (1, 1)])
    assert calls[3] == (6, [(1, 1), (2, 0), (2, 1)])
    # after the pops: t=2 the first plan was truncated to its prefix; t=4 prefix + appended, truncated again
    assert queues[2] == [(0, 1), (0, 2)]
    assert queues[3] == [(0, 2)]
    assert queues[4] == [(1, 0), (1, 1)]
    assert (tr.initial_wait_steps, tr.pauses, tr.underruns) == (2, 0, 0)


@pytest.mark.parametrize("m,d", [(3, 1), (3, 3), (4, 2), (4, 4), (2, 0)])
def test_realfast_executes_every_prefix_it_promised_and_never_empties_while_d_le_m(m, d):
    steps = 40
    ex, tr, calls, _ = run("realfast", m, d, steps)
    assert tr.underruns == 0 and tr.pauses == 0 and tr.initial_wait_steps == d
    for tick, prefix in calls[1:]:
        if tick + m <= steps:
            assert ex[tick:tick + m] == prefix  # the prefix is exactly what the robot then does


def test_realfast_delay_above_m_gives_counted_underruns():
    ex, tr, calls, _ = run("realfast", 2, 3, 12)
    assert ex == [W, W, W, (0, 0), (0, 1), W, (1, 0), (1, 1), W, (2, 0), (2, 1), W]
    assert tr.underruns == tr.pauses == 3  # d − m = 1 per inference after the first
    assert tr.initial_wait_steps == 3


def test_naive_async_replaces_the_queue_and_drops_the_first_d():
    ex, tr, calls, queues = run("naive-async", 3, 2, 8)
    assert ex == [W, W, (0, 2), (0, 3), (1, 2), (1, 3), (2, 2), (2, 3)]
    assert all(c[1] is None for c in calls)
    assert queues[2] == [(0, 3), (0, 4), (0, 5)]
    assert tr.pauses == 0


def test_naive_async_chunk_shorter_than_twice_the_delay_underruns():
    ex, tr, _, _ = run("naive-async", 2, 3, 9, first=4)
    assert ex == [W, W, W, (0, 3), W, W, (1, 3), W, W]
    assert tr.underruns == 4


def test_restricted_equals_realfast_at_delay_s():
    a = run("restricted", 4, 1, 30, s=3)
    b = run("realfast", 4, 3, 30)
    assert a[0] == b[0] and a[2] == b[2] and a[3] == b[3]
    assert (a[1].inferences, a[1].initial_wait_steps, a[1].pauses) == (b[1].inferences, b[1].initial_wait_steps, 0)


def test_measured_latency_goes_through_the_delay_rule():
    # 30 ms at 12.5 ms per step: floor(2.4) + 1 = 3; with 7.5 ms external latency exactly 3 periods, which is
    # late for that tick: 4; with 8 ms: 4 (build-dp's strict boundary)
    for ext, d in ((0.0, 3), (0.0075, 4), (0.008, 4)):
        _, tr, _, _ = run("sync", 2, None, 12, first=2, latencies=(30.0,),
                          delay=DelayModel(fixed_steps=None, period_s=0.0125, external_latency_s=ext))
        assert set(tr.delays) == {d} and tr.initial_wait_steps == d
        assert tr.latencies_ms[0] == 30.0 and tr.tokens[:2] == [10, 11]


def test_decode_failures_append_nothing_and_are_counted():
    ex, tr, calls, _ = run("sync", 2, 0, 6, first=2, valid=[True, False])
    assert ex == [(0, 0), (0, 1), W, (2, 0), (2, 1), W]
    assert tr.decode_failures == 2 and tr.pauses == 2
    # realfast: a failure leaves fewer than m queued; the next one restarts without a prefix
    ex, tr, calls, _ = run("realfast", 2, 1, 8, valid=[True, False, True, True])
    assert tr.decode_failures == 2 and tr.restarts >= 1
    assert calls[2][1] is None


def test_success_stops_the_episode_and_bad_configs_are_refused():
    _, tr, _, _ = run("realfast", 2, 1, 50, success_at=7)
    assert tr.success and tr.steps_to_success == 7 and tr.steps == 7
    with pytest.raises(InputError, match="unknown protocol"):
        ProtocolConfig("async")
    with pytest.raises(InputError, match="delay-steps"):
        DelayModel(fixed_steps=-1)


class _Out:
    def __init__(self, actions, next_actions, n):
        self.actions, self.next_actions, self.valid, self.n_tokens, self.loglik, self.latency_ms = (
            actions, next_actions, True, n, 0.0, 20.0)


class ContractPolicy:
    """Shaped like ``fasttok.policy.Policy`` (policy contract §6): deterministic actions, prefixes recorded."""

    horizon_steps, action_dim, state_dim, fps, template = 3, 4, 3, 80.0, "realfast"

    def __init__(self):
        self.prefixes = []

    def infer(self, obs, task, prefix=None):
        k = len(self.prefixes)
        self.prefixes.append(None if prefix is None else prefix.copy())
        rows = lambda off: np.array([[k + 1, off + i, 0.5, 1.0] for i in range(3)], dtype=np.float64)  # noqa: E731
        return _Out(rows(0), rows(3) if prefix is None else None, 7)


def test_policy_planner_first_inference_gives_both_chunks_then_the_next_m():
    from fasttok.sim.planners import PolicyPlanner

    pol = ContractPolicy()
    planner = PolicyPlanner(pol)
    assert (planner.horizon_steps, planner.first_steps, planner.supports_prefix) == (3, 6, True)
    sim = FakeSim(12)
    tr = run_episode(sim, planner, "task", ProtocolConfig("realfast", None, DelayModel(fixed_steps=None)))
    # 20 ms at 12.5 ms per step: d = 2; the first plan is A[0:3] + next_actions A[3:6]
    assert tr.delays[0] == 2 and sim.executed[:5] == [W, W, (0, 0), (0, 1), (0, 2)]
    assert pol.prefixes[0] is None and pol.prefixes[1].shape == (3, 4)
    assert tr.tokens[0] == 7
    fast = ContractPolicy()
    fast.template = "fast"
    with pytest.raises(InputError, match="prefix-conditioned"):
        run_episode(FakeSim(5), PolicyPlanner(fast), "t", ProtocolConfig("realfast"))
