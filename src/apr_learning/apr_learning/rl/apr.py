"""APR math: LSGAN loss (Eq. lsgan), gradient penalty (Eq. grad_penalty), style and total rewards."""

from __future__ import annotations

import torch

from apr_learning.rl.discriminator import Discriminator, discriminate_hands
from apr_learning.rl.replay import ReplayBuffer


def lsgan_loss(d_expert: torch.Tensor, d_policy: torch.Tensor) -> torch.Tensor:
    """Eq. lsgan without L_GP: E_D[(D - 1)²] + E_π[(D + 1)²] (expert -> +1, policy -> -1)."""
    return (d_expert - 1.0).square().mean() + (d_policy + 1.0).square().mean()


def input_gradient(disc: Discriminator, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(D(x), ∇_Φ D(x)) with a graph through the gradient, so a penalty on it trains D."""
    x = x.detach().requires_grad_(True)
    d = disc(x)
    (grad,) = torch.autograd.grad(d.sum(), x, create_graph=True)
    return d, grad


def gradient_penalty(grad: torch.Tensor, w_gp: float) -> torch.Tensor:
    """Eq. grad_penalty: L_GP = (w_gp / 2) · E_expert ‖∇_Φ D_φ(s, s')‖²."""
    return 0.5 * w_gp * grad.square().sum(-1).mean()


def discriminator_loss(
    disc: Discriminator, expert: torch.Tensor, policy: torch.Tensor, w_gp: float
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """L_D of Eq. lsgan with L_GP on the expert inputs; returns (loss, detached terms)."""
    d_expert, grad = input_gradient(disc, expert)
    d_policy = disc(policy)
    ls = lsgan_loss(d_expert, d_policy)
    gp = gradient_penalty(grad, w_gp)
    terms = {
        "lsgan": ls.detach(),
        "gp": gp.detach(),
        "d_expert": d_expert.detach().mean(),
        "d_policy": d_policy.detach().mean(),
    }
    return ls + gp, terms


def style_reward(d: torch.Tensor, style_lambda: float) -> torch.Tensor:
    """Eq. style_reward: r^S_h = max(0, 1 - λ (D_φ(s_t, s_t+1)_h - 1)²), elementwise."""
    return torch.clamp(1.0 - style_lambda * (d - 1.0).square(), min=0.0)


def combined_style_reward(d_hands: torch.Tensor, style_lambda: float) -> torch.Tensor:
    """Eq. style_combined: r^S_t = ½ (r^S_L + r^S_R); d_hands (..., 2) -> (...)."""
    if d_hands.shape[-1] != 2:
        raise ValueError(f"expected logits for 2 hands in the last axis, got shape {tuple(d_hands.shape)}")
    return style_reward(d_hands, style_lambda).mean(-1)


def total_reward(r_task: torch.Tensor, r_style: torch.Tensor, w_task: float, w_style: float) -> torch.Tensor:
    """Eq. total_reward: r_total = w_G · r^G + w_S · r^S."""
    return w_task * r_task + w_style * r_style


def apr_update(
    disc: Discriminator,
    optimizer: torch.optim.Optimizer,
    expert: torch.Tensor,
    replay: ReplayBuffer,
    *,
    updates: int,
    batch_size: int,
    w_gp: float,
    generator: torch.Generator,
) -> dict[str, float]:
    """One APR update per rollout: ``updates`` minibatch steps of L_D, expert vs replay samples.

    ``expert`` (M, 82) is the pooled reference transition set. Returns mean loss terms.
    """
    device = next(disc.parameters()).device
    sums: dict[str, float] = {"loss": 0.0, "lsgan": 0.0, "gp": 0.0, "d_expert": 0.0, "d_policy": 0.0}
    for _ in range(updates):
        e_idx = torch.randint(0, expert.shape[0], (batch_size,), generator=generator)
        e_batch = expert[e_idx].to(device)
        p_batch = replay.sample(batch_size, generator).to(device)
        loss, terms = discriminator_loss(disc, e_batch, p_batch, w_gp)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        sums["loss"] += float(loss.detach())
        for k, v in terms.items():
            sums[k] += float(v)
    return {k: v / max(updates, 1) for k, v in sums.items()}


@torch.no_grad()
def rollout_style_rewards(
    disc: Discriminator, transitions: torch.Tensor, style_lambda: float, chunk: int = 65536
) -> tuple[torch.Tensor, torch.Tensor]:
    """Style rewards for a rollout: transitions (T, N, 2, 82) -> (r^S (T, N), logits (T, N, 2))."""
    device = next(disc.parameters()).device
    flat = transitions.reshape(-1, 2, transitions.shape[-1])
    logits = torch.cat(
        [
            discriminate_hands(disc, flat[i : i + chunk].to(device)).cpu()
            for i in range(0, flat.shape[0], chunk)
        ]
    )
    logits = logits.reshape(transitions.shape[:-1])
    return combined_style_reward(logits, style_lambda), logits
