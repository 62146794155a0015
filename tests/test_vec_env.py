"""VecPianoEnv: equals single envs for the same seeds, auto-resets, propagates worker errors, closes."""

from __future__ import annotations

import numpy as np
import pytest
from apr_hand.spec import ACTION_DIM
from apr_sim.env.piano_env import PianoEnv
from apr_sim.vec.vec_env import VecPianoEnv, WorkerError
from apr_sim.world.piano_geometry import midi_to_key
from apr_sim.world.songs import Note, Song


def _short_song() -> Song:
    """0.6 s (12 control steps): episodes end quickly, so auto-reset is exercised."""
    return Song(name="short", notes=[Note(midi_to_key(62), 0.1, 0.5, 80, "right")])


@pytest.fixture(scope="module")
def vec():
    env = VecPianoEnv(_short_song(), num_envs=3, num_workers=2)
    yield env
    env.close()


def test_vec_env_matches_single_envs_across_auto_reset(vec):
    song = _short_song()
    singles = [PianoEnv(song) for _ in range(vec.num_envs)]
    obs, info = vec.reset(seed=10)
    assert obs.shape == (3, vec.observation_dim) and info["apr_features"].shape == (3, 2, 41)
    for i, env in enumerate(singles):
        o, _ = env.reset(seed=10 + i)
        np.testing.assert_array_equal(obs[i], o)
    rng = np.random.default_rng(0)
    saw_done = False
    for _ in range(vec.num_steps + 3):
        actions = rng.uniform(-1, 1, (3, ACTION_DIM)).astype(np.float32)
        obs, rew, term, trunc, info = vec.step(actions)
        for i, env in enumerate(singles):
            o, r, d, _, inf = env.step(actions[i])
            assert rew[i] == r and term[i] == d
            np.testing.assert_array_equal(info["key_activation"][i], inf["key_activation"])
            assert info["reward_terms"]["key"][i] == inf["reward_terms"]["key"]
            # tol[same-machine]: one episode stepped in a worker and in-process: identical on one machine
            np.testing.assert_allclose(info["ik_action"][i], inf["ik_action"])
            if d:
                saw_done = True
                np.testing.assert_array_equal(info["final_observation"][i], o)
                assert info["final_info"]["mask"][i]
                env.reset(seed=0)  # the vec env drew a new seed; without noise any seed is equal
                o = env.reset(seed=0)[0]
            np.testing.assert_array_equal(obs[i], o)
    assert saw_done and not trunc.any()


def test_worker_exception_carries_its_traceback(vec):
    bad = np.zeros((3, ACTION_DIM), dtype=np.float32)
    bad[2, 0] = np.nan  # validated inside the worker's PianoEnv.step
    with pytest.raises(WorkerError, match="ActionError") as err:
        vec.step(bad)
    assert "Traceback" in str(err.value) and "env.py" in str(err.value)
    with pytest.raises(ValueError, match=r"\(3, 47\)"):
        vec.step(np.zeros((2, ACTION_DIM)))
    vec.reset(seed=0)  # still usable afterwards


def test_close_is_clean_and_idempotent():
    env = VecPianoEnv(_short_song(), num_envs=1, num_workers=1, start_method="spawn")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (1, env.observation_dim)
    procs = list(env._procs)
    env.close()
    env.close()
    assert all(not p.is_alive() for p in procs)
    with pytest.raises(RuntimeError, match="closed"):
        env.reset()


def test_batched_info_has_every_step_info_field_nested_as_the_env_info():
    """The schema table is the one source: each field's batched array equals the single env's
    value at the same path, and the nesting (reward_terms.*) is the env's."""
    from apr_sim.env.step_info import STEP_INFO

    song = _short_song()
    env = PianoEnv(song)
    env.reset(seed=4)
    _, _, _, _, single = env.step(np.zeros(ACTION_DIM, np.float32))
    with VecPianoEnv(song, 1, 1) as vec:
        vec.reset(seed=4)
        _, _, _, _, batched = vec.step(np.zeros((1, ACTION_DIM), np.float32))
    for f in STEP_INFO:
        want, got = single, batched
        for key in f.path:
            want, got = want[key], got[key]
        assert got.shape == (1, *f.shape) and got.dtype == np.dtype(f.dtype), f.path
        np.testing.assert_array_equal(got[0], np.asarray(want, dtype=f.dtype), err_msg=str(f.path))
