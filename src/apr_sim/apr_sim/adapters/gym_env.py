"""PianoEnv / VecPianoEnv behind Gymnasium's ``Env`` and ``VectorEnv`` (Stable-Baselines3, skrl, rsl_rl).

``PianoGymEnv`` wraps one ``PianoEnv`` (whose own API stays as it is): Box observation
float32[obs_dim], Box residual action float32[47] in [-1, 1], ``reset(seed=..., options=...)``,
the ``step`` 5-tuple with a float reward and bool flags, ``render()`` in ``rgb_array`` mode. A
seeded reset seeds the env itself; an unseeded one draws its seed from ``np_random`` (as
``VecPianoEnv`` does on auto-reset), so a gymnasium ``SyncVectorEnv`` of these equals
``PianoVectorEnv`` for a seed.

``PianoVectorEnv`` wraps the vectorised env of any backend (``shm``, ``ray`` or ``warp``): batched
spaces, ``reset(seed=s)`` seeding env i with s + i (``warp``: one generator for all its worlds,
seeded with s), same-step auto-reset (``metadata["autoreset_mode"]``) with the terminal
observations in ``info["final_obs"]`` (masked by ``info["_final_obs"]``); the other info arrays are
the backend's (terminal-step values on the done rows).

Importing this module registers ``gymnasium.make("APRPianist/Piano-v0", song=...)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from apr_hand.spec import ACTION_DIM
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from apr_sim.env.config import EnvConfig
from apr_sim.env.piano_env import PianoEnv
from apr_sim.world.songs import Song

ENV_ID = "APRPianist/Piano-v0"


def observation_space(obs_dim: int) -> spaces.Box:
    """The (unbounded) observation box of one env."""
    return spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)


def action_space() -> spaces.Box:
    """The residual action box δa ∈ [-1, 1]^47 (the env clips to it in ``ctrl_range`` mode)."""
    return spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)


class PianoGymEnv(gym.Env):
    """One ``PianoEnv`` as a ``gymnasium.Env`` (see module docstring)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        song: Song | str | Path,
        *,
        songs_dir: str | Path | None = None,
        config: EnvConfig | None = None,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (640, 480),
    ) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode {render_mode!r} unsupported: use None or 'rgb_array'")
        self.env = PianoEnv(song, songs_dir=songs_dir, config=config)
        self.observation_space = observation_space(self.env.observation_dim)
        self.action_space = action_space()
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.env.config.control_dt)}
        self._render_size = render_size
        self._renderer = None
        self._last_info: dict[str, Any] = {}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        env_seed = seed if seed is not None else int(self.np_random.integers(2**31))
        obs, info = self.env.reset(seed=env_seed)
        self._last_info = info
        return np.array(obs, dtype=np.float32), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(np.asarray(action, dtype=np.float32))
        self._last_info = info
        return np.array(obs, dtype=np.float32), float(reward), bool(terminated), bool(truncated), info

    def render(self) -> np.ndarray | None:
        """An RGB frame (H, W, 3) of the current state with the goal / pressed keys tinted."""
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode: pass render_mode='rgb_array'")
            return None
        from apr_sim.media.render import FrameRenderer, RenderConfig, key_geom_groups

        if self._renderer is None:
            w, h = self._render_size
            keys = key_geom_groups(self.env.model, self.env.index.key_joint_ids)
            self._renderer = FrameRenderer(self.env.model, RenderConfig(width=w, height=h), keys)
        info = self._last_info
        return self._renderer.render(self.env.data, info.get("goal_keys"), info.get("key_activation"))

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class PianoVectorEnv(VectorEnv):
    """The vectorised env of a backend (``shm``, ``ray`` or ``warp``; ``backend_kwargs`` go to its
    constructor, e.g. ``device="cuda"`` for ``warp``) as a ``gymnasium.vector.VectorEnv``."""

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        song: Song | str | Path,
        num_envs: int,
        num_workers: int | None = None,
        songs_dir: str | Path | None = None,
        config: EnvConfig | None = None,
        backend: str = "shm",
        **backend_kwargs: Any,
    ) -> None:
        from apr_sim.vec.vec_backends import make_vec_env

        self.vec = make_vec_env(backend, song, num_envs, num_workers, songs_dir, config, **backend_kwargs)
        self.num_envs = self.vec.num_envs
        self.single_observation_space = observation_space(self.vec.observation_dim)
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if isinstance(seed, list | tuple):
            if list(seed) != list(range(seed[0], seed[0] + self.num_envs)):
                raise ValueError("seed lists must be consecutive (env i gets seed[0] + i): pass an int")
            seed = seed[0]
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(2**31))
        obs, info = self.vec.reset(seed=seed)
        return obs.astype(np.float32, copy=False), info

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        obs, reward, terminated, truncated, info = self.vec.step(np.asarray(actions, dtype=np.float32))
        done = info["done"]
        final = np.full(self.num_envs, None, dtype=object)
        for i in np.flatnonzero(done):
            final[i] = info["final_observation"][i]
        info["final_obs"], info["_final_obs"] = final, done.copy()
        return obs, reward.astype(np.float64), terminated, truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        self.vec.close()


if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point="apr_sim.adapters.gym_env:PianoGymEnv")
