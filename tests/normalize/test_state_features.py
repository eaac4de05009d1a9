"""State feature maps (:mod:`fasttok.state_features`): the values they append, and how ``auto`` resolves."""

from __future__ import annotations

import numpy as np
import pytest

from fasttok.errors import InputError
from fasttok.state_features import (
    METAWORLD_RELATIVE,
    METAWORLD_STATE_NAMES,
    RAW,
    resolve_state_features,
    state_features,
)


def test_metaworld_relative_keeps_the_observation_and_appends_offsets_in_its_units():
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(5, 7, 39))  # any leading shape
    f = METAWORLD_RELATIVE.apply(obs)
    assert f.shape == (5, 7, 54) and np.array_equal(f[..., :39], obs)
    hand, obj0, obj1, goal, prev_hand = obs[..., 0:3], obs[..., 4:7], obs[..., 11:14], obs[..., 36:39], obs[..., 18:21]
    want = np.concatenate([obj0 - hand, obj1 - hand, goal - hand, goal - obj0, hand - prev_hand], axis=-1)
    assert np.allclose(f[..., 39:], want, rtol=0, atol=1e-15)
    names = METAWORLD_RELATIVE.names(METAWORLD_STATE_NAMES)
    assert len(names) == 54 and names[39:42] == ["obj0_minus_hand_x", "obj0_minus_hand_y", "obj0_minus_hand_z"]
    assert names[-3:] == ["hand_step_x", "hand_step_y", "hand_step_z"]
    with pytest.raises(InputError, match="take 39-dimensional states, got 38"):
        METAWORLD_RELATIVE.apply(np.zeros(38))


def test_raw_is_the_identity_for_any_dimension():
    x = np.arange(6.0).reshape(2, 3)
    assert np.array_equal(RAW.apply(x), x) and RAW.names(["a", "b", "c"]) == ["a", "b", "c"] and RAW.is_raw


def test_auto_picks_relative_features_only_for_states_named_as_meta_world_s():
    assert resolve_state_features("auto", METAWORLD_STATE_NAMES, 39) is METAWORLD_RELATIVE
    generic = tuple(f"observation.state[{i}]" for i in range(39))  # a 39-D source that does not name its states
    assert resolve_state_features("auto", generic, 39) is RAW
    assert resolve_state_features("auto", None, None) is RAW
    assert resolve_state_features("metaworld-relative", generic, 39) is METAWORLD_RELATIVE  # on request
    with pytest.raises(InputError, match="needs 39-dimensional states; the source has 3"):
        resolve_state_features("metaworld-relative", ("x", "y", "z"), 3)
    with pytest.raises(InputError, match="unknown state features 'polar'"):
        state_features("polar")



def test_metaworld_positions_are_the_world_frame_xyz_triples_and_an_all_zero_object_is_absent():
    names = METAWORLD_STATE_NAMES
    assert [names[c] for c in METAWORLD_RELATIVE.positions] == [
        "hand_x", "obj0_x", "obj1_x", "prev_hand_x", "prev_obj0_x", "prev_obj1_x", "goal_x"]
    assert all(names[c + 1].endswith("_y") and names[c + 2].endswith("_z") for c in METAWORLD_RELATIVE.positions)
    obs = np.ones((2, 3, 39))
    obs[1, :, 11:14] = 0.0  # a task with one object reports the second as zeros
    obs[1, :, 29:32] = 0.0
    obs[0, 0, 4:7] = [0.0, 0.0, 0.5]  # one zero coordinate is still a position
    present = METAWORLD_RELATIVE.positions_present(obs)
    assert present.shape == (2, 3, 7)
    assert present[0].all() and np.array_equal(present[1], np.tile([True, True, False, True, True, False, True], (3, 1)))
    hand_at_origin = np.zeros((1, 39))  # the hand and goal are never optional
    assert np.array_equal(METAWORLD_RELATIVE.positions_present(hand_at_origin)[0], [True] + [False] * 2 + [True] + [False] * 2 + [True])
    assert RAW.positions == () and RAW.positions_present(obs).shape == (2, 3, 0)
