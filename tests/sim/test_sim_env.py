"""Meta-World tasks: seeded layouts, exact state copies, the no-op, experts through every protocol."""

from __future__ import annotations

import numpy as np
import pytest

from fasttok.errors import InputError
from fasttok.sim.env import ALL_TASKS, INSTRUCTIONS, MT10, STATE_NAMES, SimTask, noop_action, resolve_tasks
from fasttok.sim.experts import Expert
from fasttok.sim.planners import ExpertPlanner
from fasttok.sim.protocols import DelayModel, ProtocolConfig, run_episode


@pytest.fixture(scope="module")
def reach():
    sim = SimTask("reach-v3")
    yield sim
    sim.close()


def test_task_lists_match_metaworld():
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS, MT10_V3
    from metaworld.policies import ENV_POLICY_MAP

    assert set(ALL_TASKS) == set(ALL_V3_ENVIRONMENTS) and len(ALL_TASKS) == 50
    assert list(MT10) == list(MT10_V3)
    assert set(ALL_TASKS) <= set(ENV_POLICY_MAP)
    assert len(set(INSTRUCTIONS.values())) == 50 and len(STATE_NAMES) == 39


def test_resolve_tasks_suites_short_names_and_unknown():
    assert resolve_tasks("mt10") == list(MT10)
    assert resolve_tasks("reach,push-v3,reach-v3") == ["reach-v3", "push-v3"]
    assert len(resolve_tasks("mt50")) == 50
    with pytest.raises(InputError, match="unknown Meta-World task 'pick-plac'.*pick-place-v3"):
        resolve_tasks("pick-plac")


def test_each_seed_is_a_new_reproducible_layout_on_one_env(reach):
    a = reach.reset(3).copy()
    b = reach.reset(4).copy()
    assert not np.allclose(a[-3:], b[-3:])  # another goal
    assert np.array_equal(reach.reset(3), a)  # the same layout again, same env object
    assert reach.fps == pytest.approx(80.0) and reach.max_steps == 500


def test_snapshot_restore_is_exact_and_planning_leaves_the_sim_alone(reach):
    expert = Expert("reach-v3")
    reach.reset(5)
    for _ in range(7):
        reach.step(expert.act(reach.obs))
    snap = reach.snapshot()
    ahead = [reach.step(expert.act(reach.obs))[0].copy() for _ in range(10)]
    reach.restore(snap)
    again = [reach.step(expert.act(reach.obs))[0].copy() for _ in range(10)]
    assert np.array_equal(np.array(ahead), np.array(again))
    reach.restore(snap)
    plan = expert.plan(reach, 6, prefix=np.zeros((3, 4)))
    assert np.array_equal(reach.obs, snap.obs) and reach.t == snap.t
    # the plan is what the expert does after executing the prefix
    for a in np.zeros((3, 4)):
        reach.step(a)
    for k in range(6):
        assert np.allclose(plan[k], expert.act(reach.obs))
        reach.step(plan[k])


def test_noop_holds_the_last_gripper_command():
    assert np.array_equal(noop_action(None), [0, 0, 0, -1.0])
    assert np.array_equal(noop_action(np.array([0.3, -0.2, 0.1, 0.8])), [0, 0, 0, 0.8])


@pytest.mark.parametrize("protocol,d", [("sync", 2), ("realfast", 2), ("naive-async", 2), ("restricted", 2)])
@pytest.mark.parametrize("task", ["reach-v3", "drawer-close-v3"])
def test_expert_succeeds_through_each_protocol(task, protocol, d):
    sim = SimTask(task, max_steps=300)
    sim.reset(11)
    planner = ExpertPlanner(Expert(task), 4, 4 if protocol == "sync" else 8)
    tr = run_episode(sim, planner, sim.instruction, ProtocolConfig(protocol, None, DelayModel(fixed_steps=d)))
    sim.close()
    assert tr.success, (task, protocol, tr.steps)
    assert tr.initial_wait_steps == d
    if protocol == "sync":
        # every later inference holds the robot d steps (a success during the last hold cuts it short)
        assert d * (tr.inferences - 2) < tr.pauses <= d * (tr.inferences - 1)
    else:
        assert tr.pauses == tr.underruns == 0  # d ≤ m keeps the queue fed
