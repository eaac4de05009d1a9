"""RealtimeRunner: the wall-clock server/client keeps the realfast protocol's bookkeeping, tick by tick.

A gated policy (each ``infer`` blocks until the test releases it) makes the
number of control ticks that pass during a decode exact, so the landing rules
are checked without timing; the last test runs the real tiny ``Policy``.
"""

from __future__ import annotations

import threading
import traceback

import numpy as np
import pytest

from fasttok.errors import InputError
from fasttok.policy.realtime import RealtimeRunner

M, D = 4, 2
WAIT = 10.0  # seconds: a generous bound for a thread hand-off, never a timing assertion


START = 100.0  # the label of start()'s observation; step t hands in an observation labelled t


class Out:
    def __init__(self, actions, valid=True, next_actions=None):
        self.actions, self.valid, self.next_actions, self.latency_ms = actions, valid, next_actions, 1.0


class GatedPolicy:
    """Call c returns actions [c, i] (i = step within its plan); blocks until released; records (obs label, prefix)."""

    template = "realfast"
    horizon_steps = M
    action_dim = D

    def __init__(self, fail: set[int] = frozenset(), raise_on: int | None = None, width: int = D, m: int = M,
                 rows: int | None = None):
        self.calls: list[tuple[float, np.ndarray | None]] = []
        self.entered = threading.Semaphore(0)
        self.release = threading.Semaphore(0)
        self.fail, self.raise_on, self.width, self.horizon_steps = fail, raise_on, width, m
        self.rows = m if rows is None else rows

    def infer(self, obs, task, prefix=None):
        c = len(self.calls)
        self.calls.append((float(obs[0]), None if prefix is None else np.array(prefix)))
        self.entered.release()
        assert self.release.acquire(timeout=WAIT)
        if c == self.raise_on:
            raise InputError("state vector has 5 dimensions; the policy takes 3")
        m = self.horizon_steps
        chunk = np.array([[c, i] + [0] * (self.width - 2) for i in range(self.rows)], float)
        if prefix is None:
            return Out(chunk, c not in self.fail, np.array([[c, m + i] + [0] * (self.width - 2) for i in range(m)], float))
        return Out(chunk, c not in self.fail)


HOLD = (-1.0, -1.0)


class Hold:
    """The hold action (-1, -1); records the ``last`` it was given."""

    def __init__(self):
        self.lasts: list[tuple[float, ...] | None] = []

    def __call__(self, last):
        self.lasts.append(None if last is None else tuple(last))
        return np.array(HOLD)


def entered(p: GatedPolicy) -> None:
    assert p.entered.acquire(timeout=WAIT), "the server did not start a decode"


def land(runner: RealtimeRunner, p: GatedPolicy, n: int) -> None:
    p.release.release()
    assert runner.wait_for_chunks(n, WAIT)


def finish(runner: RealtimeRunner, p: GatedPolicy) -> None:
    """Let every decode still to come run, then stop the server."""
    p.release.release(1000)
    assert runner.close()


def steps(runner: RealtimeRunner, k: int) -> list[tuple[float, ...]]:
    """k control periods; step t hands in an observation labelled t."""
    out = []
    for _ in range(k):
        out.append(tuple(runner.step(np.full(3, float(runner.stats().ticks)))))
    return out


def call(p: GatedPolicy, c: int, obs: float, prefix) -> None:
    """Decode c started from the observation labelled ``obs`` with ``prefix`` (None: none)."""
    got_obs, got_prefix = p.calls[c]
    assert got_obs == obs
    if prefix is None:
        assert got_prefix is None
    else:
        np.testing.assert_array_equal(got_prefix, prefix)


def test_a_chunk_landing_in_time_follows_the_prefix_and_its_delay_is_counted_in_ticks():
    p = GatedPolicy()
    r = RealtimeRunner(p, "reach", hold=Hold()).start(np.full(3, START))
    entered(p)
    assert steps(r, 2) == [HOLD] * 2  # ticks 0, 1: initial wait, the robot holds
    land(r, p, 1)
    call(p, 0, START, None)
    assert r.queued().tolist() == [[0, i] for i in range(2 * M)]  # A[0:2m] whole; no decode until the next step
    assert steps(r, 1) == [(0, 0)]  # tick 2
    entered(p)
    call(p, 1, 2, [[0, 0], [0, 1], [0, 2], [0, 3]])  # o_2 with A[2:6]
    assert r.queued().tolist() == [[0, 1], [0, 2], [0, 3]]  # truncated to the prefix's queued part
    assert steps(r, 2) == [(0, 1), (0, 2)]  # ticks 3, 4
    land(r, p, 2)  # k = 2 steps, d = 3 ≤ m: appended behind the prefix's rest
    assert r.queued().tolist() == [[0, 3], [1, 0], [1, 1], [1, 2], [1, 3]]
    assert steps(r, 1) == [(0, 3)]  # tick 5
    entered(p)
    call(p, 2, 5, [[0, 3], [1, 0], [1, 1], [1, 2]])  # A[5:9]: decode 1 planned ticks 6 … 9
    s = r.stats()
    assert (s.ticks, s.initial_wait_ticks, s.underruns, s.inferences, s.late_chunks, s.restarts) == (6, 2, 0, 2, 0, 0)
    assert s.delays == [2, 3] and s.latencies_ms == [1.0, 1.0]
    finish(r, p)


def test_a_late_chunk_runs_whole_from_where_the_robot_stopped():
    p = GatedPolicy()
    hold = Hold()
    r = RealtimeRunner(p, "reach", hold=hold).start(np.full(3, START))
    entered(p)
    land(r, p, 1)  # no step yet: d = 0, the plan A[0:8] queued whole
    assert r.stats().delays == [0]
    assert steps(r, 1) == [(0, 0)]  # tick 0
    entered(p)
    call(p, 1, 0, [[0, 0], [0, 1], [0, 2], [0, 3]])
    executed = steps(r, 6)  # ticks 1 … 6: the prefix runs out, then three ticks of hold
    assert executed == [(0, 1), (0, 2), (0, 3), HOLD, HOLD, HOLD]
    assert hold.lasts == [(0, 3)] * 3  # hold gets the last action popped
    with pytest.warns(RuntimeWarning, match="d = 7 control steps, more than m = 4"):
        land(r, p, 2)  # planned for ticks 4 … 7, landed before tick 7: eval's rule, queued whole
    s = r.stats()
    assert (s.underruns, s.late_chunks, s.restarts, s.delays[-1]) == (3, 1, 0, 7)
    assert r.queued().tolist() == [[1, i] for i in range(M)]
    assert steps(r, 1) == [(1, 0)]  # tick 7
    entered(p)
    call(p, 2, 7, [[1, 0], [1, 1], [1, 2], [1, 3]])
    finish(r, p)


def test_a_failed_decode_appends_nothing_and_the_run_goes_on():
    p = GatedPolicy(fail={1})
    r = RealtimeRunner(p, "reach", hold=Hold()).start(np.full(3, START))
    entered(p)
    land(r, p, 1)
    steps(r, 1)
    entered(p)
    call(p, 1, 0, [[0, 0], [0, 1], [0, 2], [0, 3]])
    land(r, p, 2)  # failed: nothing appended, the queue is still the prefix's rest
    assert r.stats().decode_failures == 1
    assert r.queued().tolist() == [[0, 1], [0, 2], [0, 3]]
    assert steps(r, 1) == [(0, 1)]  # tick 1: two left behind it, fewer than m − 1
    entered(p)
    call(p, 2, 1, None)
    land(r, p, 3)  # d = 1: the plan for ticks 1 … 8 without tick 1's action
    assert r.queued().tolist() == [[2, i] for i in range(1, 2 * M)]
    assert r.stats().restarts == 1
    finish(r, p)


def test_start_wait_blocks_until_the_first_chunk_is_queued():
    p = GatedPolicy()
    p.release.release()  # the first decode may run at once
    r = RealtimeRunner(p, "reach", hold=Hold()).start(np.full(3, START), wait=True, timeout=WAIT)
    assert len(r.queued()) == 2 * M and r.stats().initial_wait_ticks == 0
    assert steps(r, 1) == [(0, 0)]
    finish(r, p)


def test_start_wait_closes_the_runner_when_the_first_decode_fails_or_is_late():
    p = GatedPolicy(fail={0})
    p.release.release()
    r = RealtimeRunner(p, "reach", hold=Hold())
    with pytest.raises(InputError, match="the first decode did not give a valid chunk"):
        r.start(np.full(3, START), wait=True, timeout=WAIT)
    with pytest.raises(InputError, match="the runner is closed"):
        r.step(np.zeros(3))
    p = GatedPolicy()  # never released in time
    r = RealtimeRunner(p, "reach", hold=Hold())
    with pytest.raises(InputError, match="did not land within 0.2 s"):
        r.start(np.full(3, START), wait=True, timeout=0.2)
    finish(r, p)  # the decode in flight lands nowhere; the server stops
    assert r.stats().ticks == 0 and r.error is None


def test_close_with_a_decode_in_flight_says_the_server_has_not_stopped():
    p = GatedPolicy()
    r = RealtimeRunner(p, "reach", hold=Hold()).start(np.full(3, START))
    entered(p)
    assert r.close(timeout=0.05) is False  # the decode is still running
    with pytest.raises(InputError, match="the runner is closed"):
        r.step(np.zeros(3))
    p.release.release()
    assert r.close(timeout=WAIT) is True
    assert len(r.queued()) == 0  # the late decode landed nowhere


def test_an_error_in_the_server_reaches_the_control_loop():
    p = GatedPolicy(raise_on=0)
    r = RealtimeRunner(p, "reach", hold=Hold()).start(np.full(3, START))
    entered(p)
    p.release.release()
    assert not r.wait_for_chunks(1, WAIT)  # the server stopped on the error
    assert isinstance(r.error, InputError)
    for _ in range(2):  # on every step: the server plans no more
        with pytest.raises(InputError, match="state vector has 5 dimensions"):
            r.step(np.zeros(3))
    assert r.close()  # raised already: not again
    frames = [f.name for f in traceback.extract_tb(r.error.__traceback__)]
    assert "infer" in frames  # the original keeps the server's traceback
    p2 = GatedPolicy(raise_on=0)
    p2.release.release()
    with pytest.raises(InputError, match="state vector has 5 dimensions"):
        RealtimeRunner(p2, "reach", hold=Hold()).start(np.full(3, START), wait=True, timeout=WAIT)


def test_an_error_no_step_has_raised_is_raised_by_close_and_a_wrong_chunk_is_one():
    p = GatedPolicy(width=3)  # chunks of 3 dims for a 2-dim policy
    r = RealtimeRunner(p, "reach", hold=Hold()).start(np.full(3, START))
    entered(p)
    p.release.release()
    assert not r.wait_for_chunks(1, WAIT)
    with pytest.raises(InputError, match=r"the policy returned actions of shape \(4, 3\); expected \(4, 2\)"):
        r.close()
    assert r.close()  # once
    p = GatedPolicy(rows=3)  # 3 steps for m = 4
    r = RealtimeRunner(p, "reach", hold=Hold()).start(np.full(3, START))
    entered(p)
    p.release.release()
    assert not r.wait_for_chunks(1, WAIT)
    with pytest.raises(InputError, match=r"shape \(3, 2\); expected \(4, 2\)"):
        r.step(np.zeros(3))
    r.close()


def test_with_m_1_a_step_that_held_restarts_instead_of_sending_the_hold_as_prefix():
    p = GatedPolicy(m=1, fail={2})
    r = RealtimeRunner(p, "reach", hold=Hold()).start(np.full(3, START))
    entered(p)
    land(r, p, 1)  # A[0:2]
    assert steps(r, 1) == [(0, 0)]  # tick 0
    entered(p)
    call(p, 1, 0, [[0, 0]])  # the prefix is a_0 alone; nothing queued behind it
    assert steps(r, 2) == [HOLD, HOLD]  # ticks 1, 2
    with pytest.warns(RuntimeWarning, match="d = 3 control steps, more than m = 1"):
        land(r, p, 2)
    assert steps(r, 1) == [(1, 0)]  # tick 3: the late chunk, whole
    entered(p)
    call(p, 2, 3, [[1, 0]])
    land(r, p, 3)  # fails: nothing queued
    assert steps(r, 1) == [HOLD]  # tick 4 held: no a_4 to condition on
    entered(p)
    call(p, 3, 4, None)
    land(r, p, 4)  # d = 1: the restart's plan for ticks 4, 5 without tick 4's
    assert r.queued().tolist() == [[3, 1]]
    s = r.stats()
    assert (s.restarts, s.decode_failures, s.late_chunks, s.underruns) == (1, 1, 1, 3)
    finish(r, p)


def test_a_first_decode_retried_from_a_step_counts_that_step_in_its_delay():
    p = GatedPolicy(fail={0})
    r = RealtimeRunner(p, "reach", hold=Hold()).start(np.full(3, START))
    entered(p)
    land(r, p, 1)  # failed: the next step's observation starts another first decode
    assert steps(r, 1) == [HOLD]  # tick 0
    entered(p)
    call(p, 1, 0, None)
    assert steps(r, 1) == [HOLD]  # tick 1
    land(r, p, 2)
    s = r.stats()
    assert s.delays == [0, 2] and s.initial_wait_ticks == 2 and s.restarts == 0
    assert r.queued().tolist() == [[1, i] for i in range(2 * M)]  # the robot held still: the whole plan
    finish(r, p)


def test_the_action_returned_is_a_copy_and_close_inside_hold_does_not_deadlock():
    p = GatedPolicy()
    p.release.release()
    r = RealtimeRunner(p, "reach", hold=Hold()).start(np.full(3, START), wait=True, timeout=WAIT)
    entered(p)  # the first decode's
    a = r.step(np.full(3, 0.0))
    a[:] = 99.0  # the caller clips or scales it in place
    entered(p)
    call(p, 1, 0, [[0, 0], [0, 1], [0, 2], [0, 3]])
    finish(r, p)

    p = GatedPolicy()
    results: list[bool] = []
    r = RealtimeRunner(p, "reach", hold=lambda last: (results.append(r.close(timeout=None)), np.array(HOLD))[1])
    r.start(np.full(3, START))
    entered(p)  # the first decode is in flight, so the queue is empty and step() calls hold
    t = threading.Thread(target=r.step, args=(np.zeros(3),))
    t.start()
    t.join(WAIT)
    assert not t.is_alive() and results == [False]  # returned at once, without joining the server
    p.release.release(1000)
    assert r.close(timeout=WAIT)




def test_bad_uses_are_refused_in_one_line():
    class Fast(GatedPolicy):
        template = "fast"

    with pytest.raises(InputError, match="template realfast"):
        RealtimeRunner(Fast(), "reach", hold=Hold())
    with pytest.raises(InputError, match="hold must be a function"):
        RealtimeRunner(GatedPolicy(), "reach", hold=np.zeros(2))  # type: ignore[arg-type]
    p = GatedPolicy()
    r = RealtimeRunner(p, "reach", hold=lambda last: np.zeros(3))
    with pytest.raises(InputError, match="runner.start"):
        r.step(np.zeros(3))
    r.start(np.zeros(3))
    with pytest.raises(InputError, match=r"hold returned an action of shape \(3,\); expected \(2,\)"):
        r.step(np.zeros(3))
    assert r.stats().ticks == 0  # the refused step counted nothing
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
