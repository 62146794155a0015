"""APR discriminator diagnostics: D on held-out reference vs policy transitions, and the "tells".

Logged at each periodic evaluation so a run shows whether D still separates the two sets and, if
so, which Φ dimensions give the policy away (a feature the policy cannot change is a tell that no
amount of training removes).
"""

from __future__ import annotations

from typing import Final

import numpy as np
import torch
from apr_hand.constants import FINGERS
from apr_hand.spec import FEATURE_JOINTS

from apr_learning.rl.discriminator import Discriminator

# Names of the 82 transition dimensions: [Φ(s_t), Φ(s_t+1)], Φ = [q̄ (18), q̄̇ (18), z̄ (5)].
PHI_NAMES: Final[tuple[str, ...]] = (
    tuple(f"q_{j}" for j in FEATURE_JOINTS)
    + tuple(f"qd_{j}" for j in FEATURE_JOINTS)
    + tuple(f"z_{t}" for t in FINGERS)
)
TRANSITION_NAMES: Final[tuple[str, ...]] = tuple(f"{n}(t)" for n in PHI_NAMES) + tuple(
    f"{n}(t+1)" for n in PHI_NAMES
)


def split_holdout(
    expert: torch.Tensor, fraction: float, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """(training rows, held-out rows) of the expert set: a random ``fraction`` held out (≥ 1 row when
    fraction > 0 and at least one row stays for training)."""
    n = expert.shape[0]
    k = 0 if fraction <= 0 else min(max(1, round(fraction * n)), n - 1)
    perm = torch.randperm(n, generator=generator)
    return expert[perm[k:]], expert[perm[:k]]


def separation(policy: np.ndarray, expert: np.ndarray) -> np.ndarray:
    """Per-dimension standardised mean difference |μ_π − μ_E| / pooled σ (0 where both are constant)."""
    policy, expert = np.asarray(policy, dtype=np.float64), np.asarray(expert, dtype=np.float64)
    pooled = np.sqrt(0.5 * (policy.var(0) + expert.var(0)))
    diff = np.abs(policy.mean(0) - expert.mean(0))
    return np.divide(diff, pooled, out=np.where(diff > 0, np.inf, 0.0), where=pooled > 1e-12)


@torch.no_grad()
def discriminator_diagnostics(
    disc: Discriminator, expert_holdout: torch.Tensor, policy: torch.Tensor, top_k: int = 5
) -> tuple[dict[str, float], list[tuple[str, float]]]:
    """Scalars (mean D on each set, accuracy of sign(D) at telling them apart) and the ``top_k``
    transition dimensions that separate policy from expert most, as (name, separation)."""
    device = next(disc.parameters()).device
    d_exp = disc(expert_holdout.to(device)).reshape(-1).cpu()
    d_pol = disc(policy.to(device)).reshape(-1).cpu()
    acc_exp = float((d_exp > 0).float().mean())
    acc_pol = float((d_pol < 0).float().mean())
    scalars = {
        "d_holdout_expert": float(d_exp.mean()),
        "d_holdout_policy": float(d_pol.mean()),
        "accuracy_expert": acc_exp,
        "accuracy_policy": acc_pol,
        "accuracy": 0.5 * (acc_exp + acc_pol),
    }
    sep = separation(policy.cpu().numpy(), expert_holdout.cpu().numpy())
    order = np.argsort(-sep)[:top_k]
    return scalars, [(TRANSITION_NAMES[i], float(sep[i])) for i in order]
