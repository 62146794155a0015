"""What a vectorised piano env offers a trainer, declared instead of probed with ``hasattr``.

Every backend (``apr_sim.vec.vec_env.VecPianoEnv``, ``apr_sim.vec.ray_vec_env.RayVecPianoEnv``,
``apr_sim.batched.warp_env.WarpPianoEnv``) is a ``VecEnv``: N envs with batched numpy arrays, the
auto-reset rule of ``PianoEnv`` and the step info of ``step_info.STEP_INFO``. What it can do
beyond that it says in two class attributes:

* ``supports_async``: it is an ``AsyncVecEnv`` — ``step_async(residuals, rows)`` starts a step of
  a contiguous row group and ``step_wait(rows)`` collects it, so a trainer can sample one group's
  actions while another steps (``apr_learning.rl.collect``);
* ``on_device``: it is a ``DeviceVecEnv`` — ``reset_tensors`` / ``step_tensors`` take and return
  tensors on ``device``, so the whole rollout stays there (``apr_learning.rl.collect``).
"""

from __future__ import annotations

from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class VecEnv(Protocol):
    """N piano envs stepped together (host arrays)."""

    num_envs: int
    observation_dim: int
    action_dim: int
    supports_async: ClassVar[bool]
    on_device: ClassVar[bool]

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]: ...

    def step(self, residuals: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]: ...

    def close(self) -> None: ...


@runtime_checkable
class AsyncVecEnv(VecEnv, Protocol):
    """A ``VecEnv`` whose row groups step while the caller works (``supports_async``)."""

    def step_async(self, residuals: np.ndarray, rows: slice) -> None: ...

    def step_wait(self, rows: slice) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]: ...


@runtime_checkable
class DeviceVecEnv(VecEnv, Protocol):
    """A ``VecEnv`` whose worlds live on ``device`` and step on tensors there (``on_device``)."""

    device: Any

    def reset_tensors(self, seed: int | None = None) -> tuple[Any, dict[str, Any]]: ...

    def step_tensors(self, residual: Any) -> dict[str, Any]: ...
