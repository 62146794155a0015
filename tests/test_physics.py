"""The physics behind both piano envs: one interface (apr_sim.env.physics.Physics), two engines."""

from __future__ import annotations

import os

import mujoco
import numpy as np
import pytest
from apr_sim.env.config import EnvConfig
from apr_sim.env.physics import MujocoPhysics, Physics
from apr_sim.env.piano_env import PianoEnv


@pytest.fixture(scope="module")
def env() -> PianoEnv:
    return PianoEnv("c_major_scale", config=EnvConfig(ik_loop="cached"))


def test_the_cpu_env_runs_on_mujoco_physics_views(env):
    assert isinstance(env.physics, Physics) and isinstance(env.physics, MujocoPhysics)
    env.reset(seed=0)
    p = env.physics
    for name in ("qpos", "qvel", "ctrl", "site_xpos"):  # views of MjData, not copies
        assert np.shares_memory(getattr(p, name), getattr(env.data, name)), name
    with pytest.raises(ValueError, match="one world"):
        p.reset(rows=np.array([True]))


def test_a_control_step_is_n_substeps_then_kinematics(env):
    env.reset(seed=0)
    bare = mujoco.MjData(env.model)
    bare.qpos[:], bare.qvel[:], bare.ctrl[:] = env.data.qpos, env.data.qvel, env.data.ctrl
    bare.act[:], bare.qacc_warmstart[:] = env.data.act, env.data.qacc_warmstart
    env.physics.step()
    for _ in range(env.n_substeps):
        mujoco.mj_step(env.model, bare)
    mujoco.mj_kinematics(env.model, bare)
    np.testing.assert_array_equal(env.physics.qpos, bare.qpos)
    np.testing.assert_array_equal(env.physics.site_xpos, bare.site_xpos)  # sites at the new qpos


def test_warp_physics_worlds_are_independent_and_reset_by_row():
    pytest.importorskip("mujoco_warp")
    torch = pytest.importorskip("torch")
    from apr_sim.batched.warp_physics import WarpPhysics

    host = PianoEnv("c_major_scale", config=EnvConfig(ik_loop="cached"))
    host.reset(seed=0)
    device = os.environ.get("APR_WARP_TEST_DEVICE", "cpu")  # scripts/gpu_check.sh sets cuda
    p = WarpPhysics(host.model, 3, host.n_substeps, host.layout.forearm_geoms, device)
    assert isinstance(p, Physics)
    p.reset()
    start = p.qpos.clone()
    p.ctrl[:] = torch.as_tensor(host.data.ctrl, dtype=torch.float32, device=p.device)
    p.ctrl[1, 0] += 0.3  # world 1 moves differently
    p.step()
    assert torch.equal(p.qpos[0], p.qpos[2]) and not torch.equal(p.qpos[0], p.qpos[1])
    assert not torch.equal(p.qpos[0], start[0])
    p.reset(torch.tensor([False, True, False], device=p.device))
    assert torch.equal(p.qpos[1], start[1]) and not torch.equal(p.qpos[0], start[0])
    assert p.forearms_collide().shape == (3,) and not bool(p.forearms_collide().any())
