"""APR discriminator D_φ: R^82 -> FC 1024 -> ReLU -> FC 256 -> ReLU -> FC 1, shared over both hands."""

from __future__ import annotations

import math

import torch
from apr_hand.spec import FEATURE_DIM, TRANSITION_DIM
from torch import nn

from apr_learning.rl.policy import orthogonal_init

__all__ = ["FEATURE_DIM", "TRANSITION_DIM", "Discriminator", "discriminate_hands", "hand_transitions"]


class Discriminator(nn.Module):
    """D_φ([Φ(s), Φ(s')]) -> unbounded LSGAN logit (no sigmoid/tanh).

    Orthogonal init: gain √2 for hidden layers, 1.0 for the output head (paper). An optional fixed
    input standardisation (expert mean/std) lives in buffers; it is part of D, so ∇_Φ D is still
    taken with respect to the raw features Φ.
    """

    def __init__(self, in_dim: int = TRANSITION_DIM, hidden: tuple[int, ...] = (1024, 256)) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        last = in_dim
        for width in hidden:
            layers += [orthogonal_init(nn.Linear(last, width), math.sqrt(2.0)), nn.ReLU()]
            last = width
        layers.append(orthogonal_init(nn.Linear(last, 1), 1.0))
        self.net = nn.Sequential(*layers)
        self.register_buffer("in_mean", torch.zeros(in_dim))
        self.register_buffer("in_std", torch.ones(in_dim))

    def set_input_normalization(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Fix the input standardisation (e.g. to the expert set's moments)."""
        self.in_mean.copy_(mean)
        self.in_std.copy_(torch.clamp(std, min=1e-3))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits of shape x.shape[:-1]."""
        return self.net((x - self.in_mean) / self.in_std).squeeze(-1)


def hand_transitions(phi_t: torch.Tensor, phi_next: torch.Tensor) -> torch.Tensor:
    """[Φ_h(s_t), Φ_h(s_t+1)] per hand: (..., 2, 41) x 2 -> (..., 2, 82) (input of Eq. shared_disc)."""
    if phi_t.shape != phi_next.shape or phi_t.shape[-1] != FEATURE_DIM:
        raise ValueError(
            f"expected two (..., 2, {FEATURE_DIM}) feature arrays, got {phi_t.shape}, {phi_next.shape}"
        )
    return torch.cat([phi_t, phi_next], dim=-1)


def discriminate_hands(disc: Discriminator, transitions: torch.Tensor) -> torch.Tensor:
    """Eq. shared_disc: d_L = D_φ([Φ_L(s_t), Φ_L(s_t+1)]), d_R likewise, with the SAME D_φ.

    ``transitions`` (..., 2, 82) -> logits (..., 2) in (left, right) order.
    """
    return disc(transitions)
