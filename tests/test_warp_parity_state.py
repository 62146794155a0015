"""Parity by construction: from one physics state, both backends give the same task quantities.

For each of 40 steps of a Warp world (the prior plus a random residual), the host ``PianoEnv`` is put
in the Warp world's own state (its float32 qpos, read as float64; ``mj_kinematics`` for the sites),
and each quantity the Warp env reports is compared with what ``PianoEnv``'s code computes from that
state: key states and activations, hand joints, fingertips, Φ (from the previous and this state),
the three reward terms and the observation frame. One test per quantity; no trajectories compared
(``bench/warp_parity.py`` measures how whole episodes agree).
"""

from __future__ import annotations

import os

import mujoco
import numpy as np
import pytest

pytest.importorskip("mujoco_warp")

from apr_hand.features import FeatureStream  # noqa: E402
from apr_sim.batched.warp_env import WarpPianoEnv  # noqa: E402
from apr_sim.env.piano_env import PianoEnv  # noqa: E402
from apr_sim.env.reward import forearm_reward, key_press_reward, sustain_reward  # noqa: E402
from apr_sim.world.piano_geometry import SUSTAIN_ACTIVATION_THRESHOLD  # noqa: E402
from apr_sim.world.scene import SUSTAIN_TRAVEL  # noqa: E402

pytestmark = pytest.mark.timeout(1200)
DEVICE = os.environ.get("APR_WARP_TEST_DEVICE", "cpu")
STEPS = 40


@pytest.fixture(scope="module")
def envs():
    """One Warp world and a host env of the same song (built once: the Warp one compiles)."""
    return WarpPianoEnv("twinkle", 1, device=DEVICE), PianoEnv("twinkle")


@pytest.fixture(scope="module")
def pairs(envs):
    return state_pairs(*envs)


def state_pairs(warp: WarpPianoEnv, cpu: PianoEnv, steps: int = STEPS) -> list[dict]:
    """Per step: {quantity: (Warp's value for world 0, PianoEnv's from the same state)}."""
    obs, info = warp.reset(seed=0)
    cpu.reset(seed=0)
    layout = cpu.layout
    stream = FeatureStream(cpu.config.control_dt)
    stream.reset(warp.world_state(0)["qpos"][layout.hand_qpos])  # the reset state's Φ: zero velocity
    rng = np.random.default_rng(0)
    out = []
    for _ in range(steps):
        residual = cpu.prior_residual() + rng.normal(0.0, 0.3, cpu.action_dim)
        obs, _, _, _, iw = warp.step(residual[None].astype(np.float32))
        q = warp.world_state(0)["qpos"]  # the Warp world's own state
        cpu.data.qpos[:] = q
        mujoco.mj_kinematics(cpu.model, cpu.data)
        angles = q[layout.key_qpos]
        key_state = np.clip(angles / layout.key_max_angles, 0.0, 1.0)
        sustain = float(np.clip(q[layout.sustain_qpos] / SUSTAIN_TRAVEL, 0.0, 1.0))
        t = int(iw["t"][0])
        goal = cpu.tables.goal[t]
        sites = cpu.data.site_xpos[layout.site_ids].reshape(2, 6, 3)
        hand_joints = q[layout.hand_qpos]
        phi = stream.push(hand_joints, sites[:, 1:, 2] - sites[:, :1, 2])
        nxt = min(t + 1, cpu.num_steps - 1)
        collide = cpu.physics.forearms_collide()
        cpu._a_ik = warp.prior_action[0]  # the frame shows the next step's prior: Warp's own
        frame = cpu._make_frame(nxt, key_state, sustain).copy()
        # tol[any-x86]: activations compared only 1e-6 rad away from the threshold (float32 angles there)
        margin = np.abs(angles - layout.key_on_angle) > 1e-6
        out.append({
            "key_state": (iw["key_state"][0], key_state),
            "key_activation": (iw["key_activation"][0][margin], (angles >= layout.key_on_angle)[margin]),
            "sustain_state": (iw["sustain_state"][0], sustain),
            "hand_joints": (iw["hand_joints"][0], hand_joints),
            "fingertips": (iw["fingertips"][0], sites[:, 1:]),
            "apr_features": (iw["apr_features"][0], phi),
            "reward_key": (iw["reward_terms"]["key"][0],
                           key_press_reward(goal[:-1] > 0.5, key_state, angles >= layout.key_on_angle)),
            "reward_sustain": (iw["reward_terms"]["sustain"][0],
                               sustain_reward(goal[-1], float(sustain >= SUSTAIN_ACTIVATION_THRESHOLD))),
            "reward_forearm": (iw["reward_terms"]["forearm"][0], forearm_reward(collide)),
            "observation_frame": (obs[0][-cpu.frame_dim :], frame),
        })  # fmt: skip
    return out


# quantity -> (atol, why); every comparison is of one state, so none depends on a trajectory.
TOLERANCES = {
    # tol[any-x86] (block): float32 worlds read as float64 on both sides; maxima measured over the 40
    # steps on this machine in brackets
    "key_state": (0.0, "the same float64 division of the same angles [0]"),
    "key_activation": (0.0, "the same comparison, away from the threshold [0]"),
    "sustain_state": (0.0, "the same float64 division [0]"),
    "hand_joints": (0.0, "the same qpos [0]"),
    "fingertips": (1e-5, "MuJoCo Warp's float32 kinematics vs MuJoCo's float64 [4.7e-8 m]"),
    "apr_features": (1e-5, "Φ's heights from those float32 sites, stored float32 [2.7e-7]"),
    "reward_key": (1e-9, "the same formula in torch and numpy, float64 [5e-20]"),
    "reward_sustain": (0.0, "a 0/1 pedal activation against a 0/1 goal [0]"),
    "reward_forearm": (0.0, "the same collision decision (Warp's boxes vs the meshes) [0]"),
    "observation_frame": (0.0, "float32 frames of one state, Warp's own a^IK in both [0]"),
}


@pytest.mark.parametrize("quantity", sorted(TOLERANCES))
def test_one_state_one_quantity(pairs, quantity):
    atol, why = TOLERANCES[quantity]
    for step, p in enumerate(pairs):
        got, want = (np.asarray(x, dtype=np.float64) for x in p[quantity])
        assert got.shape == want.shape, (quantity, step)
        # tol[any-x86]: per TOLERANCES (one physics state, both backends' code)
        np.testing.assert_allclose(got, want, rtol=0, atol=atol, err_msg=f"{quantity} step {step}: {why}")


def test_one_control_step_of_physics_from_one_state(envs):
    """MuJoCo (float64, C) and MuJoCo Warp (float32) from the same qpos, qvel and ctrl, one control
    step (10 substeps): how far apart the next states are. Measured on this machine over these 40
    steps: max |Δq| per step has median 2e-5 rad; the worst steps (0.05 rad) are distal finger joints
    (LFJ1, MFJ2: tendon-driven, free of servo stiffness) while 20-40 contacts are active: the two
    engines' contact solvers are not the same algorithm, so the bounds below state that, not a
    round-off."""
    warp, cpu = envs
    warp.reset(seed=0)
    cpu.reset(seed=0)
    layout, rng = cpu.layout, np.random.default_rng(0)
    arm, keys = [], []
    for _ in range(STEPS):
        before = warp.world_state(0)
        residual = cpu.prior_residual() + rng.normal(0.0, 0.3, cpu.action_dim)
        warp.step(residual[None].astype(np.float32))
        after = warp.world_state(0)
        mujoco.mj_resetData(cpu.model, cpu.data)
        cpu.data.qpos[:], cpu.data.qvel[:], cpu.data.ctrl[:] = before["qpos"], before["qvel"], after["ctrl"]
        for _ in range(cpu.n_substeps):
            mujoco.mj_step(cpu.model, cpu.data)
        dq = np.abs(cpu.data.qpos - after["qpos"])
        arm.append(dq[layout.arm_qpos].max())
        keys.append(dq[layout.key_qpos].max())
    # tol[any-x86] (block): two contact solvers, not round-off (docstring): measured median 2e-5 rad,
    # max 0.051 rad (arm and hand joints), keys max 0.007 rad; bounds 50x, 4x and 7x those
    assert np.median(arm) < 1e-3 and np.median(keys) < 1e-3
    assert max(arm) < 0.2 and max(keys) < 0.05
