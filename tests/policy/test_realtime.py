"""RealtimeRunner: the wall-clock server/client keeps the realfast protocol's bookkeeping, tick by tick.

A gated policy (each ``infer`` blocks until the test releases it) makes the
number of control ticks that pass during a decode exact, so the landing rules
are checked without timing; the last test runs the real tiny ``Policy``.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from fasttok.errors import InputError
from fasttok.policy.realtime import RealtimeRunner

M, D = 4, 2
WAIT = 10.0  # seconds: a generous bound for a thread hand-off, never a timing assertion


class Out:
    def __init__(self, actions, valid=True, next_actions=None):
        self.actions, self.valid, self.next_actions, self.latency_ms = actions, valid, next_actions, 1.0


class GatedPolicy:
    """Call c returns actions [c, i] (i = step within its plan); blocks until released; records its prefix."""

    template = "realfast"
    horizon_steps = M
    action_dim = D

    def __init__(self, fail: set[int] = frozenset(), raise_on: int | None = None):
        self.calls: list[np.ndarray | None] = []
        self.entered = threading.Semaphore(0)
        self.release = threading.Semaphore(0)
        self.fail, self.raise_on = fail, raise_on

    def infer(self, obs, task, prefix=None):
        c = len(self.calls)
        self.calls.append(None if prefix is None else np.array(prefix))
        self.entered.release()
        assert self.release.acquire(timeout=WAIT)
        if c == self.raise_on:
            raise InputError("state vector has 5 dimensions; the policy takes 3")
        chunk = np.array([[c, i] for i in range(M)], float)
        if prefix is None:
            return Out(chunk, c not in self.fail, np.array([[c, M + i] for i in range(M)], float))
        return Out(chunk, c not in self.fail)


def hold(last):
    return np.array([-1.0, -1.0])


def entered(p: GatedPolicy) -> None:
    assert p.entered.acquire(timeout=WAIT), "the server did not start a decode"


def land(runner: RealtimeRunner, p: GatedPolicy, n: int) -> None:
    p.release.release()
    assert runner.wait_for_chunks(n, WAIT)


def finish(runner: RealtimeRunner, p: GatedPolicy) -> None:
    """Let every decode still to come run, then stop the server."""
    p.release.release(1000)
    runner.close()


def steps(runner: RealtimeRunner, k: int) -> list[tuple[float, float]]:
    return [tuple(runner.step(np.zeros(3))) for _ in range(k)]


def test_a_chunk_landing_in_time_follows_the_prefix_and_its_delay_is_counted_in_ticks():
    p = GatedPolicy()
    r = RealtimeRunner(p, "reach", hold=hold).start(np.zeros(3))
    entered(p)
    assert steps(r, 2) == [(-1, -1)] * 2  # initial wait: the robot holds
    land(r, p, 1)
    assert p.calls[0] is None
    entered(p)  # observations arrived while it ran: the server re-plans at once, on the queue's first m
    np.testing.assert_array_equal(p.calls[1], [[0, i] for i in range(M)])
    assert r.queued().tolist() == [[0, i] for i in range(M)]  # A[0:2m] truncated to that prefix
    assert steps(r, 2) == [(0, 0), (0, 1)]
    land(r, p, 2)  # 2 ticks ≤ m: appended behind the prefix's last m − 2 actions
    entered(p)
    expected = [[0, 2], [0, 3], [1, 0], [1, 1]]
    np.testing.assert_array_equal(p.calls[2], expected)
    assert r.queued().tolist() == expected
    s = r.stats()
    assert (s.ticks, s.initial_wait_ticks, s.underruns, s.inferences, s.late_chunks, s.restarts) == (4, 2, 0, 2, 0, 0)
    assert s.delays == [2, 2] and s.latencies_ms == [1.0, 1.0]
    finish(r, p)


def test_a_late_chunk_is_queued_without_the_actions_whose_ticks_have_passed():
    p = GatedPolicy()
    r = RealtimeRunner(p, "reach", hold=hold).start(np.zeros(3))
    entered(p)
    land(r, p, 1)
    steps(r, 1)
    entered(p)
    np.testing.assert_array_equal(p.calls[1], [[0, i] for i in range(1, M + 1)])
    executed = steps(r, M + 2)  # the prefix runs out, then two ticks of hold
    assert executed == [(0, 1), (0, 2), (0, 3), (0, 4), (-1, -1), (-1, -1)]
    with pytest.warns(RuntimeWarning, match="a decode took 6 control steps, more than m = 4"):
        land(r, p, 2)
    s = r.stats()
    assert (s.underruns, s.late_chunks, s.delays[-1]) == (2, 1, M + 2)
    entered(p)  # fewer than m are queued: the next decode restarts without a prefix
    assert p.calls[2] is None
    assert r.queued().tolist() == [[1, 2], [1, 3]]  # A[m:2m] without its two passed ticks
    assert steps(r, 3) == [(1, 2), (1, 3), (-1, -1)]
    land(r, p, 3)
    assert r.stats().restarts == 1 and r.stats().underruns == 3
    entered(p)  # the restart's plan without its 3 elapsed ticks, truncated to the next prefix
    np.testing.assert_array_equal(p.calls[3], [[2, i] for i in range(3, 3 + M)])
    finish(r, p)


def test_a_failed_decode_appends_nothing_and_the_run_goes_on():
    p = GatedPolicy(fail={1})
    r = RealtimeRunner(p, "reach", hold=hold).start(np.zeros(3))
    entered(p)
    land(r, p, 1)
    steps(r, 1)
    entered(p)
    land(r, p, 2)  # failed: nothing appended, the queue is still the prefix
    assert r.stats().decode_failures == 1
    assert r.queued().tolist() == [[0, i] for i in range(1, M + 1)]
    assert steps(r, 1) == [(0, 1)]  # m − 1 left: the next decode restarts
    entered(p)
    assert p.calls[2] is None
    land(r, p, 3)
    assert r.queued().tolist() == [[2, i] for i in range(2 * M)]
    assert r.stats().restarts == 1
    finish(r, p)


def test_start_wait_blocks_until_the_first_chunk_is_queued():
    p = GatedPolicy()
    p.release.release()  # the first decode may run at once
    r = RealtimeRunner(p, "reach", hold=hold).start(np.zeros(3), wait=True, timeout=WAIT)
    assert len(r.queued()) == 2 * M and r.stats().initial_wait_ticks == 0
    assert steps(r, 1) == [(0, 0)]
    finish(r, p)


def test_an_error_in_the_server_reaches_the_control_loop():
    p = GatedPolicy(raise_on=0)
    r = RealtimeRunner(p, "reach", hold=hold).start(np.zeros(3))
    entered(p)
    p.release.release()
    assert not r.wait_for_chunks(1, WAIT)  # the server stopped on the error
    for _ in range(2):  # on every step: the server plans no more
        with pytest.raises(InputError, match="state vector has 5 dimensions"):
            r.step(np.zeros(3))
    r.close()  # does not raise it again
    p2 = GatedPolicy(raise_on=0)
    p2.release.release()
    with pytest.raises(InputError, match="state vector has 5 dimensions"):
        RealtimeRunner(p2, "reach", hold=hold).start(np.zeros(3), wait=True, timeout=WAIT)


def test_bad_uses_are_refused_in_one_line():
    class Fast(GatedPolicy):
        template = "fast"

    with pytest.raises(InputError, match="template realfast"):
        RealtimeRunner(Fast(), "reach", hold=hold)
    with pytest.raises(InputError, match="hold must be a function"):
        RealtimeRunner(GatedPolicy(), "reach", hold=np.zeros(2))  # type: ignore[arg-type]
    p = GatedPolicy()
    r = RealtimeRunner(p, "reach", hold=lambda last: np.zeros(3))
    with pytest.raises(InputError, match="runner.start"):
        r.step(np.zeros(3))
    r.start(np.zeros(3))
    with pytest.raises(InputError, match=r"hold returned an action of shape \(3,\); expected \(2,\)"):
        r.step(np.zeros(3))
    with pytest.raises(InputError, match="already started"):
        r.start(np.zeros(3))
    finish(r, p)


@pytest.mark.filterwarnings("ignore:a decode took:RuntimeWarning")  # the loop is unpaced: chunks may land late
def test_the_real_tiny_policy_runs_under_the_runner(tmp_path):
    """A trained tiny run: every executed action is one the policy planned, or a counted hold."""
    from test_policy_train import tiny, write_demo_npz

    from fasttok.policy import Policy
    from fasttok.policy.train import main

    data = write_demo_npz(tmp_path / "few.npz", n_episodes=2, T=10)
    main(tiny(data, tmp_path / "run", steps=20, checkpoint_every=20))
    policy = Policy.load(tmp_path / "run")
    policy.warmup()
    d = np.load(data)
    planned: set[tuple[float, ...]] = set()

    class Recording:
        template, horizon_steps, action_dim = policy.template, policy.horizon_steps, policy.action_dim

        def infer(self, obs, task, prefix=None):
            out = policy.infer(obs, task, prefix)
            planned.update(map(tuple, out.actions if prefix is not None else [*out.actions, *out.next_actions]))
            return out

    with RealtimeRunner(Recording(), str(d["tasks"][0]), hold=lambda last: np.full(policy.action_dim, 7.0)) as r:
        r.start(d["states"][0], wait=True, timeout=120)
        executed = [r.step(d["states"][t % len(d["states"])]) for t in range(30)]
        s = r.stats()
    assert (s.ticks, s.initial_wait_ticks, s.decode_failures) == (30, 0, 0)
    assert s.inferences >= 1 and len(s.delays) == s.inferences == len(s.latencies_ms)
    holds = [a for a in executed if np.all(a == 7.0)]
    assert len(holds) == s.underruns
    for a in executed:
        assert a.shape == (policy.action_dim,) and np.all(np.isfinite(a))
        assert tuple(a) in planned or np.all(a == 7.0)
