"""Gymnasium interfaces: PianoGymEnv passes check_env, PianoVectorEnv equals gymnasium's own
SyncVectorEnv of PianoGymEnvs for a seed, and Stable-Baselines3's PPO trains on the env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from apr_sim.adapters.gym_env import ENV_ID, PianoGymEnv, PianoVectorEnv
from apr_sim.env.config import EnvConfig
from apr_sim.world.piano_geometry import midi_to_key
from apr_sim.world.songs import Note, Song
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorEnv

NOISY = EnvConfig(init_qpos_noise=0.01)  # seeds matter: reset states differ per seed


def _short_song() -> Song:
    """0.6 s (12 control steps): episodes end within a few steps, so auto-reset is exercised."""
    return Song(name="short", notes=[Note(midi_to_key(62), 0.1, 0.5, 80, "right")])


def test_piano_gym_env_passes_gymnasium_check_env():
    made = gym.make(ENV_ID, song=_short_song(), config=NOISY, render_mode="rgb_array", render_size=(64, 48))
    env = made.unwrapped
    assert isinstance(env, PianoGymEnv) and env.spec.id == ENV_ID
    # spaces, reset(seed) determinism, step 5-tuple, data not reused, every render mode, close twice
    check_env(env)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs) and "apr_features" in info
    obs2, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs, obs2)
    assert not np.array_equal(obs, env.reset(seed=4)[0])  # the seed reaches the env
    o, r, term, trunc, _ = env.step(env.action_space.sample())
    assert isinstance(r, float) and type(term) is bool and type(trunc) is bool and o.dtype == np.float32
    frame = env.render()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8
    env.close()
    with pytest.raises(ValueError, match="render_mode 'human' unsupported"):
        PianoGymEnv(_short_song(), render_mode="human")


def test_vector_env_equals_gymnasium_sync_vector_env():
    song = _short_song()
    ours = PianoVectorEnv(song, num_envs=3, num_workers=2, config=NOISY)
    ref = SyncVectorEnv(
        [lambda: PianoGymEnv(song, config=NOISY) for _ in range(3)], autoreset_mode=AutoresetMode.SAME_STEP
    )
    try:
        assert isinstance(ours, VectorEnv) and ours.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
        assert ours.observation_space == ref.observation_space and ours.action_space == ref.action_space
        assert ours.single_action_space == ref.single_action_space
        o1, _ = ours.reset(seed=11)
        o2, _ = ref.reset(seed=11)
        np.testing.assert_array_equal(o1, o2)
        assert ours.observation_space.contains(o1)
        ours.action_space.seed(0)
        saw_done = False
        for _ in range(2 * ours.vec.num_steps + 2):  # two auto-resets (their seeds drawn per env)
            a = ours.action_space.sample()
            obs, rew, term, trunc, info = ours.step(a)
            r_obs, r_rew, r_term, r_trunc, r_info = ref.step(a)
            np.testing.assert_array_equal(obs, r_obs)
            np.testing.assert_array_equal(rew, r_rew)
            np.testing.assert_array_equal(term, r_term)
            np.testing.assert_array_equal(trunc, r_trunc)
            if term.any():
                saw_done = True
                np.testing.assert_array_equal(info["_final_obs"], r_info["_final_obs"])
                for i in np.flatnonzero(term):
                    np.testing.assert_array_equal(info["final_obs"][i], r_info["final_obs"][i])
        assert saw_done
        with pytest.raises(ValueError, match="consecutive"):
            ours.reset(seed=[1, 5, 9])
    finally:
        ours.close()
        ref.close()


def test_stable_baselines3_ppo_trains_on_the_env():
    sb3 = pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = PianoGymEnv("c_major_scale")
    sb3_check_env(env, warn=False)
    model = sb3.PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=2, seed=0, device="cpu",
                    policy_kwargs={"net_arch": [32, 32]}, verbose=0)  # fmt: skip
    model.learn(total_timesteps=256)
    assert model.num_timesteps >= 256
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action.astype(np.float32))
    env.close()
