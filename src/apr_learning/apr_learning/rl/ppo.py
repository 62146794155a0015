"""PPO clipped surrogate (Eq. ppo), value loss, and the minibatch update over one rollout."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from apr_learning.rl.policy import ActorCritic


def ppo_clip_loss(
    new_logprob: torch.Tensor, old_logprob: torch.Tensor, advantages: torch.Tensor, clip_coef: float
) -> torch.Tensor:
    """Eq. ppo: L = -E[min(ρ Â, clip(ρ, 1-ε, 1+ε) Â)], ρ = π_θ(a|s) / π_θold(a|s)."""
    ratio = torch.exp(new_logprob - old_logprob)
    unclipped = ratio * advantages
    clipped = torch.clamp(ratio, 1.0 - clip_coef, 1.0 + clip_coef) * advantages
    return -torch.min(unclipped, clipped).mean()


def value_loss(
    new_value: torch.Tensor, old_value: torch.Tensor, returns: torch.Tensor, clip_coef: float | None
) -> torch.Tensor:
    """½ E[(V - R)²]; with clip_coef, the pessimistic max with V clipped to old ± ε (PPO2 style)."""
    unclipped = (new_value - returns).square()
    if clip_coef is None:
        return 0.5 * unclipped.mean()
    v_clipped = old_value + torch.clamp(new_value - old_value, -clip_coef, clip_coef)
    return 0.5 * torch.max(unclipped, (v_clipped - returns).square()).mean()


def approx_kl(new_logprob: torch.Tensor, old_logprob: torch.Tensor) -> torch.Tensor:
    """Low-variance KL(old || new) estimator E[(ρ - 1) - log ρ] (Schulman's k3)."""
    log_ratio = new_logprob - old_logprob
    return ((log_ratio.exp() - 1.0) - log_ratio).mean()


@dataclass
class PPOBatch:
    """One flattened rollout: tensors with leading dimension B = num_steps·num_envs."""

    obs: torch.Tensor
    actions: torch.Tensor
    logprobs: torch.Tensor
    values: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor


def ppo_update(
    agent: ActorCritic,
    optimizer: torch.optim.Optimizer,
    batch: PPOBatch,
    *,
    epochs: int,
    num_minibatches: int,
    clip_coef: float,
    vf_coef: float,
    ent_coef: float,
    max_grad_norm: float,
    norm_adv: bool,
    clip_vloss: bool,
    target_kl: float | None,
    generator: torch.Generator,
) -> dict[str, float]:
    """Optimise Eq. ppo + vf_coef·value loss - ent_coef·entropy over shuffled minibatches.

    Returns the last epoch's mean losses, approx KL, clip fraction and explained variance.
    """
    size = batch.obs.shape[0]
    mb_size = size // num_minibatches
    stats: dict[str, list[float]] = {
        k: [] for k in ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac")
    }
    for _ in range(epochs):
        for k in stats:
            stats[k].clear()
        perm = torch.randperm(size, generator=generator).to(batch.obs.device)
        stop = False
        for start in range(0, mb_size * num_minibatches, mb_size):
            idx = perm[start : start + mb_size]
            _, logp, ent, v = agent.act(batch.obs[idx], batch.actions[idx])
            adv = batch.advantages[idx]
            if norm_adv and adv.numel() > 1:
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            pg = ppo_clip_loss(logp, batch.logprobs[idx], adv, clip_coef)
            vl = value_loss(v, batch.values[idx], batch.returns[idx], clip_coef if clip_vloss else None)
            entropy = ent.mean()
            loss = pg + vf_coef * vl - ent_coef * entropy
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), max_grad_norm)
            optimizer.step()
            with torch.no_grad():
                kl = approx_kl(logp, batch.logprobs[idx])
                clipfrac = ((logp - batch.logprobs[idx]).exp().sub(1.0).abs() > clip_coef).float().mean()
            for k, val in zip(stats, (pg, vl, entropy, kl, clipfrac), strict=True):
                stats[k].append(float(val.detach()))
            if target_kl is not None and float(kl) > target_kl:
                stop = True
                break
        if stop:
            break
    out = {k: sum(v) / max(len(v), 1) for k, v in stats.items()}
    var_y = batch.returns.var()
    out["explained_variance"] = (
        float(1.0 - (batch.returns - batch.values).var() / var_y) if var_y > 0 else 0.0
    )
    return out
