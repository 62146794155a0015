"""PianoEnv: observation dims/order and content, residual action, rewards, determinism, termination."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from apr_hand.spec import ACTION_DIM, SUSTAIN_ACTION_INDEX
from apr_learning.eval.ik_prior_eval import rollout_prior
from apr_sim.env import observation as ob
from apr_sim.env.config import EnvConfig
from apr_sim.env.piano_env import ActionError, PianoEnv
from apr_sim.world.piano_geometry import midi_to_key
from apr_sim.world.songs import Note, Song, goal_window
from apr_sim.world.trajectories import trajectory_window


def _duet() -> Song:
    """Two hands and the pedal in 2 s."""
    notes = [
        Note(midi_to_key(48), 0.2, 0.9, 70, "left"),
        Note(midi_to_key(64), 0.3, 0.7, 80, "right"),
        Note(midi_to_key(67), 0.9, 1.5, 80, "right"),
    ]
    return Song(name="duet", notes=notes, sustain=[(0.5, 1.6)])


@pytest.fixture(scope="module")
def env() -> PianoEnv:
    return PianoEnv(_duet())


def test_dims(env):
    assert env.observation_dim == ob.OBS_DIM == 4 * 1574
    assert env.action_dim == ACTION_DIM == 47
    obs, info = env.reset(seed=0)
    assert obs.shape == (env.observation_dim,) and obs.dtype == np.float32
    assert info["apr_features"].shape == (2, 41) and info["apr_features"].dtype == np.float32
    assert info["hand_joints"].shape == (2, 24)
    assert env.num_steps == env.goal.shape[0] == 32


def test_observation_components_in_table_order(env):
    obs, _ = env.reset(seed=0)
    frames = ob.unstack(obs)
    assert frames.shape == (4, ob.FRAME_DIM)
    assert np.all(frames == frames[-1])  # the stack starts filled with s_0
    f = frames[-1]
    s = ob.SLICES
    # tol[any-x86]: float32 cast of O(1) values: ≤ 1.2e-7 ≪ 1e-6
    np.testing.assert_allclose(f[s["q_hand"]], env.data.qpos[env._arm_qpos], atol=1e-6)
    np.testing.assert_array_equal(f[s["s_piano"]], 0.0)
    np.testing.assert_array_equal(f[s["goal"]], goal_window(env.goal, 0).ravel())
    np.testing.assert_array_equal(f[s["fingers"]], env.finger_indicators[0])
    # tol[any-x86]: float32 cast of O(1) values: ≤ 1.2e-7 ≪ 1e-6
    np.testing.assert_allclose(f[s["a_ik"]], env.prior_action, atol=1e-6)
    # tol[any-x86]: float32 cast of O(1) values: ≤ 1.2e-7 ≪ 1e-6
    np.testing.assert_allclose(f[s["demo"]], trajectory_window(env.targets, 0, 10).ravel(), atol=1e-6)
    obs1, *_ = env.step(np.zeros(ACTION_DIM))
    frames1 = ob.unstack(obs1)
    np.testing.assert_array_equal(frames1[:3], frames[1:])  # shifted by one frame
    np.testing.assert_array_equal(frames1[-1][s["goal"]], goal_window(env.goal, 1).ravel())


def test_residual_spans_alpha_times_each_ctrl_range(env):
    """Default (PianoMime): δa ∈ [-1, 1] moves actuator i by α·δa_i·(its ctrl range); pedal (δa+1)/2."""
    env.reset(seed=0)
    delta = np.full(ACTION_DIM, 0.5)
    delta[SUSTAIN_ACTION_INDEX] = 1.0
    delta[0] = 3.0  # clipped to 1 first, as PianoMime's CanonicalSpecWrapper(clip=True)
    _, _, _, _, info = env.step(delta)
    lo, hi = env.model.actuator_ctrlrange[env._act_ids].T
    scale = np.clip(delta, -1, 1)[:46] * 0.03 * (hi - lo)[:46]
    expected = np.clip(np.append(info["ik_action"] + scale, 1.0), lo, hi)
    # tol[any-x86] (block): the env's own float64 formula, one step: ≤ 1 ulp apart ≪ rtol 1e-7
    np.testing.assert_allclose(info["action"], expected)
    np.testing.assert_allclose(env.data.ctrl[env._act_ids], expected)
    assert info["sustain_activation"]  # the pedal servo presses within one control step
    env.reset(seed=0)
    _, _, _, _, info = env.step(env.residual_for_sustain(0.0))
    assert info["action"][SUSTAIN_ACTION_INDEX] == 0.0 and not info["sustain_activation"]


def test_absolute_residual_option():
    env = PianoEnv(_duet(), config=EnvConfig(residual_mode="absolute"))
    env.reset(seed=0)
    delta = np.full(ACTION_DIM, 0.5)
    delta[SUSTAIN_ACTION_INDEX] = 1.0
    _, _, _, _, info = env.step(delta)
    lo, hi = env.model.actuator_ctrlrange[env._act_ids].T
    expected = np.clip(np.append(info["ik_action"] + 0.03 * 0.5, 1.0), lo, hi)
    # tol[any-x86]: the env's own float64 formula, one step: ≤ 1 ulp apart ≪ rtol 1e-7
    np.testing.assert_allclose(info["action"], expected)
    with pytest.raises(ValueError, match="residual_mode"):
        EnvConfig(residual_mode="relative")


def test_reward_terms_and_info(env):
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(env.num_steps):
        _, reward, done, truncated, info = env.step(rng.uniform(-1, 1, ACTION_DIM))
        terms = info["reward_terms"]
        assert set(terms) == {"key", "sustain", "forearm"}
        # tol[any-x86]: a float64 sum of three terms; rel 1e-6 ≫ ulp
        assert reward == pytest.approx(terms["key"] + terms["sustain"] + terms["forearm"])
        assert 0.0 <= terms["key"] <= 1.0 and 0.0 <= terms["sustain"] <= 1.0
        assert info["key_activation"].shape == (88,) and info["key_activation"].dtype == bool
        assert info["goal_keys"].shape == (88,)
        assert info["fingertips"].shape == info["demo_fingertips"].shape == (2, 5, 3)
        assert info["ik_action"].shape == (46,)
        assert not truncated
    assert done  # the episode ends with the song
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(ACTION_DIM))


def test_bad_actions_raise(env):
    env.reset(seed=0)
    with pytest.raises(ActionError, match="47"):
        env.step(np.zeros(46))
    bad = np.zeros(ACTION_DIM)
    bad[3] = np.nan
    with pytest.raises(ActionError):
        env.step(bad)


def test_forearm_collision_is_detected(env):
    env.reset(seed=0)
    assert not env.physics.forearms_collide()
    ty = env.model.joint("rh_forearm_ty").qposadr[0]
    env.data.qpos[ty] = -0.3  # right forearm onto the left one (mounts are 0.3 m apart)
    mujoco.mj_forward(env.model, env.data)
    assert env.physics.forearms_collide()
    env.reset(seed=0)


def _rollout(env: PianoEnv, seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    all_obs, rewards = [obs], []
    for _ in range(n):
        obs, r, *_ = env.step(rng.uniform(-1, 1, ACTION_DIM))
        all_obs.append(obs)
        rewards.append(r)
    return np.array(all_obs), np.array(rewards)


def test_deterministic_for_a_seed():
    cfg = EnvConfig(init_qpos_noise=0.01)
    a, b = PianoEnv(_duet(), config=cfg), PianoEnv(_duet(), config=cfg)
    obs_a, r_a = _rollout(a, 7, 12)
    obs_b, r_b = _rollout(b, 7, 12)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(r_a, r_b)
    obs_c, _ = _rollout(a, 8, 0)
    assert not np.array_equal(obs_c[0], obs_a[0])  # another seed, another start


def test_ik_prior_alone_plays_ode_to_joy():
    env = PianoEnv("ode_to_joy")
    active, goal, _ = rollout_prior(env, progress=False)
    from apr_learning.eval.task_metrics import task_f1

    f1 = task_f1(active, goal).f1
    print(f"IK prior open-loop per-step F1 on ode_to_joy: {f1:.3f}")
    assert f1 > 0.6
