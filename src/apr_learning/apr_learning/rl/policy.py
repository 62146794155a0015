"""Gaussian actor-critic MLP (FC 1024-256) with running observation normalisation inside."""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.distributions import Normal


def orthogonal_init(layer: nn.Linear, gain: float) -> nn.Linear:
    """Orthogonal weights with ``gain`` and zero bias (the paper's init for D; CleanRL's for PPO)."""
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


def mlp(
    in_dim: int, hidden: tuple[int, ...], out_dim: int, out_gain: float, act: type[nn.Module]
) -> nn.Sequential:
    """Linear/activation stack: hidden layers with gain √2, the head with ``out_gain``."""
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden:
        layers += [orthogonal_init(nn.Linear(last, width), math.sqrt(2.0)), act()]
        last = width
    layers.append(orthogonal_init(nn.Linear(last, out_dim), out_gain))
    return nn.Sequential(*layers)


class RunningNorm(nn.Module):
    """Running mean/variance (parallel Welford) of observations; buffers travel with state_dict."""

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(eps, dtype=torch.float64))
        # float32 copies of μ and 1/σ, refreshed on update: the forward pass is on every env step
        self.register_buffer("mean32", torch.zeros(dim))
        self.register_buffer("inv_std32", torch.ones(dim))
        self.clip = clip
        self.eps = eps

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Fold a batch (B, dim) into the running moments."""
        x = x.reshape(-1, self.mean.shape[0]).to(torch.float64)
        b_mean, b_var, b_count = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta = b_mean - self.mean
        total = self.count + b_count
        self.mean += delta * b_count / total
        m2 = self.var * self.count + b_var * b_count + delta.square() * self.count * b_count / total
        self.var.copy_(m2 / total)
        self.count.copy_(total)
        self.mean32.copy_(self.mean)
        self.inv_std32.copy_(1.0 / torch.sqrt(self.var + self.eps))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(x - μ)/σ clipped to ±clip (float32)."""
        return torch.clamp((x - self.mean32) * self.inv_std32, -self.clip, self.clip)


class ActorCritic(nn.Module):
    """π_θ(δa | õ) = N(μ_θ(õ), diag σ²) and V_ψ(õ): separate MLP trunks, a state-independent log σ.

    Tanh hidden units keep the 1024-wide first layer well-conditioned on normalised observations.
    The actor head starts at gain 0.01 so the initial residual is ~0 (the IK prior acts alone).
    """

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], init_log_std: float, normalize_obs: bool
    ) -> None:
        super().__init__()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.obs_norm = RunningNorm(obs_dim)
        self.normalize_obs = normalize_obs
        self.actor = mlp(obs_dim, hidden, act_dim, 0.01, nn.Tanh)
        self.critic = mlp(obs_dim, hidden, 1, 1.0, nn.Tanh)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(init_log_std)))

    def norm(self, obs: torch.Tensor) -> torch.Tensor:
        """Normalised observation õ (identity when normalisation is off)."""
        return self.obs_norm(obs) if self.normalize_obs else obs

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """V_ψ(õ), shape (B,)."""
        return self.critic(self.norm(obs)).squeeze(-1)

    def dist(self, obs: torch.Tensor) -> Normal:
        """The Gaussian policy at obs."""
        mu = self.actor(self.norm(obs))
        return Normal(mu, self.log_std.exp().expand_as(mu))

    def act(
        self, obs: torch.Tensor, action: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(action, log π(action), entropy, value); samples the action when none is given."""
        x = self.norm(obs)  # once for both trunks
        mu = self.actor(x)
        d = Normal(mu, self.log_std.exp().expand_as(mu))
        if action is None:
            action = d.sample()
        return action, d.log_prob(action).sum(-1), d.entropy().sum(-1), self.critic(x).squeeze(-1)

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(action ~ π(·|obs), log π(action)): the actor alone, for rollouts (the critic's values
        are computed for the whole rollout at once afterwards, ``collect.batched_values``)."""
        d = self.dist(obs)
        action = d.sample()
        return action, d.log_prob(action).sum(-1)

    def mean_action(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action μ_θ(õ) (evaluation and export)."""
        return self.actor(self.norm(obs))
