"""The action mapping (apr_sim.env.action): Eq. residual_action, one env (numpy) or a batch (torch)."""

from __future__ import annotations

import numpy as np
import torch
from apr_hand.spec import ACTION_DIM, NUM_HAND_ACTUATORS
from apr_sim.env.action import residual_to_control


def _setup(rng):
    lo = -rng.random(ACTION_DIM)
    hi = rng.random(ACTION_DIM) + 0.1
    gain = 0.03 * (hi - lo)[:NUM_HAND_ACTUATORS]
    return lo, hi, gain


def test_ctrl_range_mode_clips_the_residual_and_maps_the_pedal():
    rng = np.random.default_rng(0)
    lo, hi, gain = _setup(rng)
    lo[NUM_HAND_ACTUATORS], hi[NUM_HAND_ACTUATORS] = 0.0, 1.0  # the pedal's range
    a_ik = (lo + hi)[:NUM_HAND_ACTUATORS] / 2
    residual = np.zeros(ACTION_DIM)
    residual[0], residual[1], residual[NUM_HAND_ACTUATORS] = 5.0, -0.5, 1.0
    act = residual_to_control(np.zeros(ACTION_DIM), a_ik, residual, gain, lo, hi, "ctrl_range")
    assert act[0] == a_ik[0] + gain[0] * 1.0  # δa clipped to 1 first
    assert act[1] == a_ik[1] - gain[1] * 0.5
    assert act[NUM_HAND_ACTUATORS] == 1.0  # (δa_47 + 1) / 2
    np.testing.assert_array_equal(act[2:NUM_HAND_ACTUATORS], a_ik[2:])
    residual[NUM_HAND_ACTUATORS] = -1.0
    assert residual_to_control(np.zeros(ACTION_DIM), a_ik, residual, gain, lo, hi, "ctrl_range")[-1] == 0.0


def test_absolute_mode_and_the_control_ranges():
    rng = np.random.default_rng(1)
    lo, hi, _ = _setup(rng)
    a_ik = hi[:NUM_HAND_ACTUATORS].copy()  # at the top of every range
    residual = np.full(ACTION_DIM, 0.5)
    act = residual_to_control(
        np.zeros(ACTION_DIM), a_ik, residual, np.ones(NUM_HAND_ACTUATORS), lo, hi, "absolute"
    )
    np.testing.assert_array_equal(act[:NUM_HAND_ACTUATORS], hi[:NUM_HAND_ACTUATORS])  # clipped to the range
    assert act[NUM_HAND_ACTUATORS] == min(0.5, hi[NUM_HAND_ACTUATORS])  # δa_47 itself, clipped


def test_a_torch_batch_equals_each_env_in_numpy():
    rng = np.random.default_rng(2)
    lo, hi, gain = _setup(rng)
    a_ik = rng.uniform(lo[:NUM_HAND_ACTUATORS], hi[:NUM_HAND_ACTUATORS], (16, NUM_HAND_ACTUATORS))
    residual = rng.normal(0.0, 1.0, (16, ACTION_DIM))
    for mode in ("ctrl_range", "absolute"):
        each = [
            residual_to_control(np.zeros(ACTION_DIM), a, r, gain, lo, hi, mode)
            for a, r in zip(a_ik, residual, strict=True)
        ]
        t = [torch.from_numpy(x) for x in (a_ik, residual, gain, lo, hi)]
        batch = residual_to_control(
            torch.zeros(16, ACTION_DIM, dtype=torch.float64), t[0], t[1], t[2], t[3], t[4], mode
        )
        np.testing.assert_array_equal(batch.numpy(), np.stack(each))  # the same float64 operations
