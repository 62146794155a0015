"""The paper's world by default: the MJCF's physics, PianoMime's prior and residual, one Φ for both
sources; the earlier choices build and step as opt-in ablation options."""

from __future__ import annotations

import numpy as np
import pytest
from apr_hand.features import FeatureStream, hand_features
from apr_hand.model import FOREARM_RANGE, HAND_MOUNT_POS
from apr_hand.spec import ACTION_DIM, FOREARM_ACTUATORS, FOREARM_JOINTS, PREFIX, SIDES
from apr_sim.env.config import EnvConfig, env_config_from_dict, env_config_to_dict
from apr_sim.env.piano_env import PianoEnv
from apr_sim.world.env_model import PhysicsConfig, env_model
from apr_sim.world.forearm import ForearmSlidesError, ik_hands_model
from apr_sim.world.ik import IKConfig
from apr_sim.world.piano_geometry import PIANO_LENGTH, midi_to_key
from apr_sim.world.songs import Note, Song


def _duet() -> Song:
    notes = [Note(midi_to_key(48), 0.2, 0.9, 70, "left"), Note(midi_to_key(64), 0.3, 0.9, 80, "right")]
    return Song(name="duet", notes=notes, sustain=[(0.5, 1.0)])


def test_default_model_is_the_mjcf_with_pianomime_forearms():
    model = env_model()
    assert model.neq == 0  # no J1 = J2 equality: the tendon J0 = J1 + J2 is the only coupling
    assert model.ntendon == 8
    for side in ("lh_", "rh_"):
        kp = [model.actuator_gainprm[model.actuator(side + a).id, 0] for a in FOREARM_ACTUATORS]
        # tol[any-x86]: MJCF literals compiled to float64: exact
        np.testing.assert_allclose(
            kp, [900.0, 900.0, 3000.0]
        )  # 3 × PianoMime's stiffness: depth, keyboard, height
        assert not any(model.actuator_forcelimited[model.actuator(side + a).id] for a in FOREARM_ACTUATORS)
        assert model.body_gravcomp[model.body(side + "ffdistal").id] == 1.0
    coupled = env_model(PhysicsConfig(distal_coupling=True))
    assert coupled.neq == 8
    no_grav = env_model(PhysicsConfig(gravity_compensation=False))
    assert no_grav.body_gravcomp[no_grav.body("rh_ffdistal").id] == 0.0


def _slides(model, side) -> tuple[np.ndarray, np.ndarray]:
    joints = [model.joint(PREFIX[side] + j).id for j in FOREARM_JOINTS]
    acts = [model.actuator(PREFIX[side] + a).id for a in FOREARM_ACTUATORS]
    return model.jnt_range[joints], model.actuator_ctrlrange[acts]


def test_forearm_slides_are_pianomimes_and_the_wide_ones_are_an_option():
    """PianoMime's slides in our axes: depth ±0.1, height −0.04…0, and along the keyboard whatever
    lets the mount reach either end of the piano; the IK's box limits are the same ranges."""
    half = PIANO_LENGTH / 2
    for side in SIDES:
        jnt, ctrl = _slides(env_model(), side)
        y = HAND_MOUNT_POS[side][1]
        # tol[any-x86] (block): MJCF literals and half ± y compiled to float64: exact to ~1e-16
        np.testing.assert_allclose(jnt, [[-0.1, 0.1], [-half - y, half - y], [-0.04, 0.0]], atol=1e-12)
        np.testing.assert_allclose(y + jnt[1], [-half, half], atol=1e-12)  # the whole keyboard
        np.testing.assert_allclose(ctrl, jnt)
        np.testing.assert_allclose(_slides(ik_hands_model(), side)[0], jnt)
        wide = env_model(PhysicsConfig(forearm_slides="wide"))
        jnt_e, ctrl_e = _slides(wide, side)
        np.testing.assert_allclose(jnt_e, [FOREARM_RANGE[j] for j in FOREARM_JOINTS])
        np.testing.assert_allclose(ctrl_e, jnt_e)
        np.testing.assert_allclose(_slides(ik_hands_model("wide"), side)[0], jnt_e)
        kp = [wide.actuator_gainprm[wide.actuator(PREFIX[side] + a).id, 0] for a in FOREARM_ACTUATORS]
        np.testing.assert_allclose(kp, [3000.0, 900.0, 900.0])  # the earlier reading: 1000 on depth
    env = PianoEnv(_duet(), config=EnvConfig(physics=PhysicsConfig(forearm_slides="wide")))
    np.testing.assert_allclose(_slides(env.ik.model, "right")[0], _slides(env.model, "right")[0])
    with pytest.raises(ForearmSlidesError, match="pianomime, wide"):
        PhysicsConfig(forearm_slides="earlier")


def test_distal_joints_split_freely_by_default():
    """Without the equality, DIP − PIP is whatever gravity, contacts and the tendon leave."""
    gaps = {}
    for coupling in (False, True):
        env = PianoEnv(_duet(), config=EnvConfig(physics=PhysicsConfig(distal_coupling=coupling)))
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        diffs = []
        for _ in range(env.num_steps):
            _, _, done, _, info = env.step(rng.uniform(-1, 1, ACTION_DIM))
            q = info["hand_joints"]  # (2, 24): J2 (PIP) before J1 (DIP) for FF/MF/RF
            diffs.append([q[h, j + 1] - q[h, j] for h in range(2) for j in (4, 8, 12)])
            if done:
                break
        gaps[coupling] = np.percentile(np.abs(diffs), 95)
    assert gaps[True] < 0.03 < 0.1 < gaps[False], gaps


def test_env_features_equal_the_dataset_features_of_the_same_trajectory():
    """One Φ for both sources: the env's online Φ of a rollout == hand_features of its joints."""
    env = PianoEnv(_duet())
    _, info = env.reset(seed=0)
    phis, joints = [info["apr_features"]], [info["hand_joints"]]
    rng = np.random.default_rng(1)
    for _ in range(20):
        _, _, _, _, info = env.step(rng.uniform(-1, 1, ACTION_DIM))
        phis.append(info["apr_features"])
        joints.append(info["hand_joints"])
    phis, joints = np.array(phis), np.array(joints)
    assert np.abs(phis[1:, :, 18:36]).max() > 0.01  # the velocities are not all zero
    for h, side in enumerate(SIDES):
        batch = hand_features(side, joints[:, h], env.config.control_dt)
        # q and q̇ bit for bit; heights from the sim's sites vs the features' FK agree to 1e-12 m.
        np.testing.assert_array_equal(phis[:, h, :36], batch[:, :36])
        # tol[any-x86]: float32 Φ; the two height paths differ by ~1e-12 m: ≤ 1 ulp ≪ 1e-6
        np.testing.assert_allclose(phis[:, h, 36:], batch[:, 36:], atol=1e-6)


def test_feature_stream_needs_a_reset():
    with pytest.raises(RuntimeError, match="reset"):
        FeatureStream(0.05).push(np.zeros((2, 24)))


ABLATIONS = {
    "distal_coupling": EnvConfig(physics=PhysicsConfig(distal_coupling=True)),
    "relaxed_ik": EnvConfig(ik=IKConfig.relaxed()),
    "open_loop": EnvConfig(ik_loop="open"),
    "cached": EnvConfig(ik_loop="cached"),
    "absolute_residual": EnvConfig(residual_mode="absolute"),
    "no_gravcomp": EnvConfig(physics=PhysicsConfig(gravity_compensation=False)),
    "stiff_forearm": EnvConfig(
        physics=PhysicsConfig(forearm_kp=(2000.0,) * 3, forearm_damping=(120.0,) * 3, forearm_force=300.0)
    ),
}


@pytest.mark.parametrize("name", sorted(ABLATIONS))
def test_ablation_options_build_step_and_round_trip(name):
    cfg = ABLATIONS[name]
    env = PianoEnv(_duet(), config=cfg)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, r, *_ = env.step(env.prior_residual())
    assert np.isfinite(obs).all() and np.isfinite(r)
    assert env_config_from_dict(env_config_to_dict(cfg)) == cfg  # survives the policy metadata


def test_unknown_env_config_keys_raise():
    with pytest.raises(ValueError, match="unknown EnvConfig.physics keys"):
        env_config_from_dict({"physics": {"distal_couplin": True}})
    with pytest.raises(ValueError, match="ik_loop"):
        EnvConfig(ik_loop="sometimes")
