"""RayVecPianoEnv (env workers as Ray actors) gives the shared-memory backend's rollout for a seed."""

from __future__ import annotations

import os
import shutil
import tempfile

import numpy as np
import pytest
from apr_hand.spec import ACTION_DIM
from apr_sim.piano_geometry import midi_to_key
from apr_sim.songs import Note, Song
from apr_sim.vec_backends import make_vec_env
from apr_sim.vec_env import WorkerError
from ray_cluster import ray_test_env
from test_pipelined_rollout import assert_same, split_steps_equal_full_steps

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # a local Ray on 127.0.0.1 only
ray_test_env()  # before ray is imported: its constants read the environment once

ray = pytest.importorskip("ray")


def _short_song() -> Song:
    """0.6 s (12 control steps): episodes end within the rollout, so auto-reset is compared too."""
    return Song(name="short", notes=[Note(midi_to_key(62), 0.1, 0.5, 80, "right")])


@pytest.fixture(scope="module")
def local_ray():
    temp = tempfile.mkdtemp(prefix="rt", dir="/tmp")  # short: Ray's socket paths must fit
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _temp_dir=temp)
    yield
    ray.shutdown()
    shutil.rmtree(temp, ignore_errors=True)


def _rollout(env, steps: int) -> list:
    rng = np.random.default_rng(0)
    out = [env.reset(seed=7)]
    for _ in range(steps):
        out.append(env.step(rng.uniform(-1, 1, (env.num_envs, ACTION_DIM)).astype(np.float32)))
    return out


def test_ray_backend_rollout_equals_shared_memory_backend(local_ray):
    song = _short_song()
    with make_vec_env("shm", song, num_envs=3, num_workers=2) as shm:
        expected = _rollout(shm, shm.num_steps + 4)
    with make_vec_env("ray", song, num_envs=3, num_workers=2) as rv:
        assert (rv.num_envs, rv.num_workers, rv.action_dim) == (3, 2, ACTION_DIM)
        got = _rollout(rv, rv.num_steps + 4)
    assert any(step[4]["done"].any() for step in expected[1:])  # an auto-reset happened
    assert_same(got, expected)  # observations, rewards, flags and every info array


def test_ray_backend_errors_name_the_env_and_close_is_idempotent(local_ray):
    rv = make_vec_env("ray", _short_song(), num_envs=2, num_workers=2)
    bad = np.zeros((2, ACTION_DIM), dtype=np.float32)
    bad[1, 0] = np.nan
    with pytest.raises(WorkerError, match="ActionError"):
        rv.step(bad)
    with pytest.raises(ValueError, match=r"\(2, 47\)"):
        rv.step(np.zeros((3, ACTION_DIM)))
    rv.reset(seed=0)  # still usable
    rv.close()
    rv.close()
    with pytest.raises(RuntimeError, match="closed"):
        rv.reset()
    with pytest.raises(ValueError, match="backend 'mpi' unknown"):
        make_vec_env("mpi", _short_song(), 1)


def test_ray_backend_step_async_equals_its_synchronous_step(local_ray):
    """Row groups 0:1 and 1:3 cut across the actors' blocks 0:2 and 2:3."""
    song = _short_song()
    split_steps_equal_full_steps(
        lambda: make_vec_env("ray", song, 3, 2), [slice(0, 1), slice(1, 3)], steps=14
    )
