"""RayVecPianoEnv (env workers as Ray actors) gives the shared-memory backend's rollout for a seed."""

from __future__ import annotations

import os
import shutil
import socket
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from apr_hand.spec import ACTION_DIM
from apr_sim.vec.ray_actor import chunks
from apr_sim.vec.vec_backends import make_vec_env
from apr_sim.vec.vec_env import WorkerError
from apr_sim.world.piano_geometry import midi_to_key
from apr_sim.world.songs import Note, Song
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
    # Loopback only: the node, and so the socket transport's listeners on the node's address
    # (127.0.0.2: Ray may swap 127.0.0.1 for the machine's outward address, see ray_cluster.py).
    ray.init(
        num_cpus=2, include_dashboard=False, log_to_driver=False, _temp_dir=temp, _node_ip_address="127.0.0.2"
    )
    yield
    ray.shutdown()
    shutil.rmtree(temp, ignore_errors=True)


def _rollout(env, steps: int) -> list:
    rng = np.random.default_rng(0)
    out = [env.reset(seed=7)]
    for _ in range(steps):
        out.append(env.step(rng.uniform(-1, 1, (env.num_envs, ACTION_DIM)).astype(np.float32)))
    return out


TRANSPORTS = ["socket", "ray"]


@pytest.mark.parametrize(
    ("transport", "num_envs", "num_workers"), [("auto", 3, 2), ("ray", 3, 2), ("ray", 5, 1)]
)
def test_ray_backend_rollout_equals_shared_memory_backend(local_ray, transport, num_envs, num_workers):
    """Both transports (``auto``: the socket one here); 5 envs on one actor: the ray transport's
    reply travels in several inline chunks."""
    song = _short_song()
    with make_vec_env("shm", song, num_envs=num_envs, num_workers=num_workers) as shm:
        expected = _rollout(shm, shm.num_steps + 4)
    with make_vec_env("ray", song, num_envs, num_workers, transport=transport) as rv:
        assert (rv.num_envs, rv.num_workers, rv.action_dim) == (num_envs, num_workers, ACTION_DIM)
        assert rv.transport == ("socket" if transport == "auto" else transport)
        for conn in rv._conns:  # a Ray on loopback: so are the actors' listeners
            with socket.fromfd(conn.fileno(), socket.AF_INET, socket.SOCK_STREAM) as sock:
                assert sock.getpeername()[0] == "127.0.0.2"
        if num_workers == 1:
            assert len(chunks(rv._hot[0].size)) > 1
        got = _rollout(rv, rv.num_steps + 4)
    assert any(step[4]["done"].any() for step in expected[1:])  # an auto-reset happened
    assert_same(got, expected)  # observations, rewards, flags and every info array


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_ray_backend_errors_name_the_env_and_close_is_idempotent(local_ray, transport):
    rv = make_vec_env("ray", _short_song(), num_envs=2, num_workers=2, transport=transport)
    try:
        _errors_and_close(rv)
    finally:
        rv.close()  # a failed check must not leave actors holding the test Ray's CPUs


def _errors_and_close(rv) -> None:
    bad = np.zeros((2, ACTION_DIM), dtype=np.float32)
    bad[1, 0] = np.nan
    with pytest.raises(WorkerError, match="ActionError"):
        rv.step(bad)
    with pytest.raises(ValueError, match=r"\(2, 47\)"):
        rv.step(np.zeros((3, ACTION_DIM)))
    rv.step_async(np.zeros((1, ACTION_DIM)), slice(0, 1))
    with pytest.raises(RuntimeError, match="pending"):
        rv.reset(seed=0)  # as the shm backend: the pending step first
    rv.step_wait(slice(0, 1))
    rv.reset(seed=0)  # still usable
    rv.close()
    rv.close()
    with pytest.raises(RuntimeError, match="closed"):
        rv.reset()
    with pytest.raises(ValueError, match="backend 'mpi' unknown"):
        make_vec_env("mpi", _short_song(), 1)
    with pytest.raises(ValueError, match="transport 'mpi' unknown"):
        make_vec_env("ray", _short_song(), 1, transport="mpi")


def _process_alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, exited but not yet reaped, counts as gone)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_ray_backend_dead_actor_is_a_worker_error(local_ray, transport):
    with make_vec_env("ray", _short_song(), num_envs=2, num_workers=2, transport=transport) as rv:
        rv.reset(seed=0)
        pid = ray.get(rv._actors[1].pid.remote(), timeout=30)
        ray.kill(rv._actors[1])
        deadline = time.monotonic() + 60
        while True:  # ray.kill is asynchronous: a call sent just after it may still run
            try:
                ray.get(rv._actors[1].ping.remote(), timeout=30)
            except ray.exceptions.RayActorError:
                break
            assert time.monotonic() < deadline, "the killed actor still answers"
            time.sleep(0.1)
        # Ray marks the actor dead before its process exits; until then its socket still serves.
        while _process_alive(pid):
            assert time.monotonic() < deadline, f"the killed actor's process {pid} is still running"
            time.sleep(0.05)
        with pytest.raises(WorkerError, match="died|ActorDiedError"):
            rv.step(np.zeros((2, ACTION_DIM), dtype=np.float32))


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_ray_backend_step_async_equals_its_synchronous_step(local_ray, transport):
    """Row groups 0:1 and 1:3 cut across the actors' blocks 0:2 and 2:3."""
    song = _short_song()
    split_steps_equal_full_steps(
        lambda: make_vec_env("ray", song, 3, 2, transport=transport), [slice(0, 1), slice(1, 3)], steps=14
    )
