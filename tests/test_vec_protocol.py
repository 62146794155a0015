"""Every env backend declares what it can do (apr_sim.env.vec_protocol) and has what it declares."""

from __future__ import annotations

import pytest
from apr_sim.env.vec_protocol import AsyncVecEnv, DeviceVecEnv, VecEnv


def backends():
    from apr_sim.vec.ray_vec_env import RayVecPianoEnv
    from apr_sim.vec.vec_env import VecPianoEnv

    out = [VecPianoEnv, RayVecPianoEnv]
    try:
        from apr_sim.batched.warp_env import WarpPianoEnv
    except ImportError:  # mujoco-warp not installed: the two host backends still hold their word
        return out
    return [*out, WarpPianoEnv]


@pytest.mark.parametrize("cls", backends(), ids=lambda c: c.__name__)
def test_each_backend_has_what_it_declares(cls):
    for name in ("reset", "step", "close"):
        assert callable(getattr(cls, name, None)), f"{cls.__name__} lacks {name}"
    assert isinstance(cls.supports_async, bool) and isinstance(cls.on_device, bool)
    for flag, protocol in (("supports_async", AsyncVecEnv), ("on_device", DeviceVecEnv)):
        extra = sorted(set(dir(protocol)) - set(dir(VecEnv)) - {"device", "_is_protocol"})
        has = all(callable(getattr(cls, m, None)) for m in extra if not m.startswith("_"))
        assert has == getattr(cls, flag), f"{cls.__name__}.{flag} is {getattr(cls, flag)}; has {extra}: {has}"


def test_a_real_env_is_a_vec_env():
    from apr_sim.vec.vec_env import VecPianoEnv

    with VecPianoEnv("c_major_scale", 2, 1) as envs:
        assert isinstance(envs, AsyncVecEnv) and not envs.on_device
        assert envs.num_envs == 2 and envs.observation_dim > 0 and envs.action_dim == 47
