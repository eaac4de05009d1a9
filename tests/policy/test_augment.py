"""Training-time state augmentation (:mod:`fasttok.policy.augment`): the scene shift moves positions, nothing else."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import LEROBOT_V3  # noqa: E402

from fasttok.errors import InputError
from fasttok.policy.augment import shifted_states
from fasttok.state_features import METAWORLD_RELATIVE


def test_shifted_states_move_every_present_position_by_one_delta_per_example_in_metres():
    rng = np.random.default_rng(3)
    states = rng.uniform(-0.5, 0.5, size=(64, 10)).astype(np.float32)
    positions = np.array([0, 4])  # x columns; y is the next one
    slope = np.linspace(1.0, 10.0, 10)  # normalized units per metre
    present = np.ones((64, 2), bool)
    present[::2, 1] = False
    out, delta = shifted_states(states, present, positions, slope, 0.03, np.random.default_rng(9))
    assert out.dtype == np.float32 and delta.shape == (64, 2)
    assert np.abs(delta).max() <= 0.03 and np.abs(delta).max() > 0.02  # uniform over the whole range
    moved = (out.astype(np.float64) - states) / slope  # back in metres
    for c in (0, 1):
        assert np.allclose(moved[:, c], delta[:, c], atol=1e-6)
        assert np.allclose(moved[1::2, 4 + c], delta[1::2, c], atol=1e-6)
        assert np.array_equal(out[::2, 4 + c], states[::2, 4 + c])  # an absent position stays as recorded
    untouched = [2, 3, 6, 7, 8, 9]
    assert np.array_equal(out[:, untouched], states[:, untouched])
    edge, _ = shifted_states(np.full((8, 10), 0.99, np.float32), np.ones((8, 2), bool), positions, slope * 100, 0.03,
                             np.random.default_rng(0))
    assert edge.max() <= 1.0 and edge.min() >= -1.0  # clipped as normalization clips


def test_training_batches_shift_positions_coherently_and_leave_offsets_and_labels_alone():
    from fasttok.policy.config import train_config
    from fasttok.policy.train import prepare

    prep = prepare(train_config("tiny", data=str(LEROBOT_V3), out="unused", state_features="metaworld-relative",
                                state_shift=0.05))
    d = prep.data
    assert d.state_shift == 0.05 and d.positions_present is not None and d.positions_present.shape == (d.n_windows, 7)
    idx = np.arange(0, d.n_windows, max(1, d.n_windows // 16))
    with_shift = d.batch(idx, np.random.default_rng(5))
    d.state_shift = 0.0
    without = d.batch(idx, np.random.default_rng(5))
    assert np.array_equal(with_shift.seqs.tokens, without.seqs.tokens)  # same prefixes, same labels
    slope = d.state_stats.slope()
    cols_x = np.asarray(METAWORLD_RELATIVE.positions)
    moved = (with_shift.states.astype(np.float64) - without.states) / slope
    present = d.positions_present[idx]
    inside = (np.abs(without.states) < 1.0) & (np.abs(with_shift.states) < 1.0)  # not clipped before or after
    for axis in (0, 1):
        c = cols_x + axis
        ok = present & inside[:, c]
        ref = np.nanmedian(np.where(ok, moved[:, c], np.nan), axis=1)  # the example's δ
        assert np.nanmax(np.abs(ref)) <= 0.05 and np.nanmax(np.abs(ref)) > 0.01
        assert np.allclose(np.where(ok, moved[:, c], ref[:, None]), ref[:, None], atol=1e-4)
    still = np.ones(with_shift.states.shape[1], bool)
    still[np.concatenate([cols_x, cols_x + 1])] = False
    assert np.array_equal(with_shift.states[:, still], without.states[:, still])  # z, gripper, quaternions, offsets


def test_a_scene_shift_outside_its_range_is_refused():
    from fasttok.policy.config import train_config

    with pytest.raises(InputError, match=r"state shift must be in \[0, 0.2\] metres"):
        train_config("tiny", state_shift=0.5)
    with pytest.raises(InputError, match="state shift"):
        train_config("tiny", state_shift=-0.01)
