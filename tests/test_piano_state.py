"""Key and pedal states and the observation frame (apr_sim.env.piano_state): one env or a batch."""

from __future__ import annotations

import numpy as np
import torch
from apr_sim.env.piano_env import PianoEnv
from apr_sim.env.piano_state import key_states, sustain_state, write_frame
from apr_sim.world.scene import SUSTAIN_TRAVEL


def test_states_of_one_env_and_of_a_batch_agree():
    env = PianoEnv("c_major_scale")
    lay = env.layout
    rng = np.random.default_rng(0)
    angles = rng.uniform(-0.01, 1.1, (8, 88)) * lay.key_max_angles
    pedal = np.concatenate([[-0.05, 1.3], rng.uniform(-0.1, 1.2, 6)]) * SUSTAIN_TRAVEL
    each = [key_states(a, lay.key_max_angles, lay.key_on_angle) for a in angles]
    state, active = key_states(torch.from_numpy(angles), torch.from_numpy(lay.key_max_angles),
                               torch.from_numpy(lay.key_on_angle))  # fmt: skip
    np.testing.assert_array_equal(state.numpy(), np.stack([s for s, _ in each]))
    np.testing.assert_array_equal(active.numpy(), np.stack([a for _, a in each]))
    assert state.min() >= 0 and state.max() <= 1 and active.any() and not active.all()
    pedals = [sustain_state(float(p)) for p in pedal]
    assert isinstance(pedals[0], float) and sustain_state(torch.from_numpy(pedal)).tolist() == pedals
    assert min(pedals) == 0.0 and max(pedals) == 1.0  # clipped at both ends


def test_the_frame_has_each_component_where_the_layout_says():
    env = PianoEnv("c_major_scale")
    obs, _ = env.reset(seed=0)
    s, t = env.layout.obs_slices, 0
    frame = obs[-env.frame_dim :]
    np.testing.assert_array_equal(frame[s["goal"]], env.tables.goal_windows[t])
    np.testing.assert_array_equal(frame[s["demo"]], env.tables.demo_windows[t])
    np.testing.assert_array_equal(frame[s["a_ik"]], env.prior_action.astype(np.float32))
    batch = torch.zeros(3, env.frame_dim)
    q = torch.from_numpy(env.data.qpos[env.layout.arm_qpos]).expand(3, -1)
    ks = torch.from_numpy(frame[s["s_piano"]]).expand(3, -1)
    sustain = torch.full((3,), float(frame[s["s_sustain"]][0]))
    write_frame(batch, s, q, ks, sustain, torch.from_numpy(env.tables.goal_windows[t]),
                torch.from_numpy(env.tables.finger_indicators[t]), torch.from_numpy(env.prior_action),
                torch.from_numpy(env.tables.demo_windows[t]))  # fmt: skip
    for row in batch.numpy():
        np.testing.assert_array_equal(row, frame)  # the same float32 casts of the same values
