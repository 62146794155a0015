"""The storage of one rollout: (T, N, ...) tensors as in CleanRL, on the host or on the device."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from apr_sim.env.step_info import STEP_SHAPE

from apr_learning.rl.ppo import PPOBatch


@dataclass
class RolloutStorage:
    """One rollout, (T, N, ...) tensors as in CleanRL; Φ per hand for the APR transitions."""

    obs: torch.Tensor  # (T, N, obs_dim), raw (the policy normalises)
    actions: torch.Tensor  # (T, N, act_dim), the sampled (unclipped) residuals
    logp: torch.Tensor  # (T, N)
    values: torch.Tensor  # (T, N)
    r_task: torch.Tensor  # (T, N), r^G
    r_aux: torch.Tensor  # (T, N), r^S (APR) or r^track (PianoMime)
    dones: torch.Tensor  # (T, N), 1 where the step ended an episode
    phi: torch.Tensor  # (T, N, 2, 41), Φ(s_t)
    phi_next: torch.Tensor  # (T, N, 2, 41), Φ(s_t+1)

    @classmethod
    def zeros(cls, steps: int, num_envs: int, obs_dim: int, act_dim: int) -> RolloutStorage:
        def z(*shape: int) -> torch.Tensor:
            return torch.zeros(steps, num_envs, *shape)

        phi = STEP_SHAPE["apr_features"]  # (2, 41): both hands' Φ, as the env's info has it
        return cls(z(obs_dim), z(act_dim), z(), z(), z(), z(), z(), z(*phi), z(*phi))

    @property
    def num_steps(self) -> int:
        return int(self.obs.shape[0])

    def to(self, device: torch.device) -> RolloutStorage:
        """The same storage on ``device`` (a rollout of batched worlds stays on theirs)."""
        return RolloutStorage(*(getattr(self, f).to(device) for f in self.__dataclass_fields__))

    def ppo_batch(self, advantages: torch.Tensor, returns: torch.Tensor, device: torch.device) -> PPOBatch:
        """The rollout flattened to B = T·N samples on ``device``, with its advantages and returns."""
        parts = (self.obs, self.actions, self.logp, self.values, advantages, returns)
        return PPOBatch(*(x.reshape(-1, *x.shape[2:]).to(device) for x in parts))
