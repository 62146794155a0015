"""Phase 1 on the device: ``collect_rollout``'s loop for a batched env that lives on the GPU.

``WarpPianoEnv.step_tensors`` returns device tensors, so the whole rollout stays there: the policy
samples on the device, the env steps on the device, every stored tensor (observations, actions,
log-probs, rewards, Φ) is written into device storage, and no data crosses to the host until the
iteration's scalars are logged (the env itself still reads a few scalars per step: its NaN check on
the residuals, whether any world ended, the IK's convergence test every 4 factorisations). Same
transitions, rewards and Φ bookkeeping as ``collect.py`` (the auto-reset rule of
``next_features``, the method's per-step reward, the per-step key F1), in torch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from apr_sim.env.vec_protocol import DeviceVecEnv

from apr_learning.methods import Method
from apr_learning.rl.collect import CRITIC_CHUNK, RolloutStats
from apr_learning.rl.config import ConfigError, TrainConfig
from apr_learning.rl.policy import ActorCritic
from apr_learning.rl.storage import RolloutStorage

_TERMS = ("key", "sustain", "forearm")


@dataclass
class DeviceCursor:
    """``collect.EnvCursor`` on the device: observations, Φ and running returns of the N envs."""

    obs: torch.Tensor  # (N, obs_dim)
    phi: torch.Tensor | None  # (N, 2, 41)
    ep_return: torch.Tensor  # (N,)

    @classmethod
    def reset(cls, envs: DeviceVecEnv, seed: int, need_features: bool) -> DeviceCursor:
        obs, info = envs.reset_tensors(seed=seed)
        phi = info.get("apr_features") if need_features else None
        if need_features and phi is None:
            raise ConfigError("the env reports no apr_features")
        return cls(
            obs.float(), None if phi is None else phi.float(), torch.zeros(obs.shape[0], device=obs.device)
        )


def step_f1_torch(active: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """``collect.step_f1`` (zero_division = 1) in torch: (N, 88) bool each -> (N,)."""
    tp = (active & goal).sum(-1)
    denom = 2 * tp + (active & ~goal).sum(-1) + (~active & goal).sum(-1)
    return torch.where(denom > 0, 2 * tp / denom.clamp(min=1), 1.0)


@torch.inference_mode()
def collect_rollout_device(
    envs: DeviceVecEnv,
    agent: ActorCritic,
    storage: RolloutStorage,
    cursor: DeviceCursor,
    cfg: TrainConfig,
    device: torch.device,
    stop: Callable[[], bool] = lambda: False,
    method: Method | None = None,
) -> RolloutStats:
    """Fill device ``storage`` with T steps of every env (module docstring); advances ``cursor``."""
    steps, n = storage.num_steps, cursor.obs.shape[0]
    step_keys = method.step_keys if method is not None else ()
    sums = torch.zeros(len(_TERMS), device=device)
    f1_sum = torch.zeros((), device=device)
    # Episode returns as they end, NaN elsewhere: a masked select per step would sync with the host.
    finished = torch.full((steps, n), float("nan"), device=device)
    for t in range(steps):
        if stop():
            return RolloutStats(torch.zeros(n), {}, 0.0, [], interrupted=True)
        action, logp = agent.sample(cursor.obs)
        storage.obs[t], storage.actions[t], storage.logp[t] = cursor.obs, action, logp
        out = envs.step_tensors(action.clamp(-cfg.policy.clip_action, cfg.policy.clip_action))
        done = out["done"]
        storage.r_task[t] = out["reward"].float()
        storage.dones[t] = done.float()
        if cursor.phi is not None:
            phi_next = out["apr_features"].float()
            storage.phi[t], storage.phi_next[t] = cursor.phi, phi_next
            cursor.phi = torch.where(done[:, None, None], out["reset_apr_features"].float(), phi_next)
        if step_keys:
            storage.r_aux[t] = method.step_reward({k: out[k] for k in step_keys})
        sums += torch.stack([out["reward_" + k].sum() for k in _TERMS]).float()
        f1_sum += step_f1_torch(out["key_activation"], out["goal_keys"]).sum()
        cursor.ep_return += out["reward"].float()
        finished[t] = torch.where(done, cursor.ep_return, float("nan"))
        cursor.ep_return = torch.where(done, 0.0, cursor.ep_return)
        cursor.obs = out["obs"].float()
    flat = storage.obs.reshape(-1, storage.obs.shape[-1])
    storage.values[:] = torch.cat([agent.value(c) for c in flat.split(CRITIC_CHUNK)]).reshape(steps, n)
    next_value = agent.value(cursor.obs)
    count = steps * n
    terms = (sums / count).tolist()  # the rollout's only host transfers
    returns = finished[~torch.isnan(finished)].tolist()
    return RolloutStats(next_value, dict(zip(_TERMS, terms, strict=True)), float(f1_sum) / count, returns)
