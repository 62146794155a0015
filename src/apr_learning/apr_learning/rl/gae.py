"""Generalised Advantage Estimation (Schulman et al. 2016), recomputed with the hybrid reward."""

from __future__ import annotations

import torch


def compute_gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    next_value: torch.Tensor,
    gamma: float,
    gae_lambda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE advantages Â_t and value targets R_t = Â_t + V(s_t), over a (T, N) rollout.

    δ_t = r_t + γ V(s_{t+1}) (1 - d_t) - V(s_t);  Â_t = δ_t + γ λ (1 - d_t) Â_{t+1}.

    ``dones[t]`` is 1 when the episode ended *at* step t (the transition s_t -> s_{t+1} was its
    last): then neither the next value nor later advantages leak across the reset. The song's
    end is a true termination in this task, so it is not bootstrapped. ``next_value`` (N,) is
    V of the observation after the last rollout step.
    """
    if rewards.shape != values.shape or rewards.shape != dones.shape:
        raise ValueError(
            f"rewards/values/dones shapes differ: {rewards.shape}, {values.shape}, {dones.shape}"
        )
    steps = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(steps)):
        v_next = next_value if t == steps - 1 else values[t + 1]
        not_done = 1.0 - dones[t].to(rewards.dtype)
        delta = rewards[t] + gamma * v_next * not_done - values[t]
        last = delta + gamma * gae_lambda * not_done * last
        advantages[t] = last
    return advantages, advantages + values
