"""APR, the paper's method: a discriminator on per-hand Φ transitions and its style reward.

Per rollout (paper, "Alternating optimisation loop", step 2): the rollout's transitions
(Φ(s_t), Φ(s_t+1)) of each hand go into a replay buffer; D takes ``disc_updates`` minibatch steps
of L_D (Eq. lsgan + Eq. grad_penalty) on reference vs replay samples; then every transition of the
rollout gets r^S = ½ Σ_h max(0, 1 − λ(D_h − 1)²) (Eq. style_reward, style_combined), weighted by
w_S in the hybrid reward. The math is in ``apr_learning.rl.apr``; this module is its bookkeeping.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from apr_learning.dataset.build import load_reference
from apr_learning.methods.base import Method, MethodContext
from apr_learning.rl.apr import apr_update, rollout_style_rewards
from apr_learning.rl.config_tree import ConfigError
from apr_learning.rl.disc_diagnostics import discriminator_diagnostics, split_holdout
from apr_learning.rl.discriminator import TRANSITION_DIM, Discriminator, hand_transitions
from apr_learning.rl.replay import ReplayBuffer
from apr_learning.rl.storage import RolloutStorage

DISC_INPUT_NORMS = ("none", "expert")


@dataclass(frozen=True)
class AprSettings:
    """The discriminator and the style reward (paper values marked (paper))."""

    w_style: float = 0.5
    """w_S, the style weight; half of w_G so style regularises without overriding key accuracy."""
    disc_hidden_sizes: tuple[int, ...] = (1024, 256)
    """D: R^82 -> FC 1024 -> ReLU -> FC 256 -> ReLU -> FC 1 (paper)."""
    disc_learning_rate: float = 1e-4
    """Adam lr of D; lower than the policy's, as in AMP, so D does not outrun the policy."""
    disc_updates: int = 10
    """Minibatch steps of D per rollout ("updated once per rollout from minibatches")."""
    disc_batch_size: int = 512
    """Expert and replay samples per D minibatch (each)."""
    style_lambda: float = 0.25
    """λ of Eq. style_reward: r = max(0, 1 - λ(D-1)²); 0.25 makes D=-1 (policy-like) give 0 (AMP)."""
    w_gp: float = 5.0
    """w_gp of Eq. grad_penalty; 5 keeps D smooth near expert data (AMP uses 5-10)."""
    replay_size: int = 100_000
    """Policy transitions (per hand, pooled) kept for D; ~4 paper rollouts so D sees recent history."""
    disc_holdout_fraction: float = 0.1
    """Share of the reference transitions kept out of D's training, to report D on unseen reference
    data (``apr_diag/*``). Not the paper's: it trains D on all 746; 0 does the same here (the
    diagnostics are then skipped). Its effect on the table is unmeasured."""
    disc_input_norm: str = field(default="none", metadata={"choices": DISC_INPUT_NORMS})
    """``none`` (Φ is already bounded to [0,1]/[-1,1] by Eq. feature_vector) or ``expert`` (z-score
    with the expert set's fixed mean/std)."""

    def validate(self) -> None:
        if self.style_lambda <= 0 or self.w_gp < 0 or self.replay_size < 1:
            raise ConfigError("apr.style_lambda must be > 0, apr.w_gp >= 0 and apr.replay_size >= 1")
        if not 0.0 <= self.disc_holdout_fraction < 1.0:
            raise ConfigError(
                f"apr.disc_holdout_fraction must be in [0, 1), got {self.disc_holdout_fraction}"
            )
        if self.disc_updates < 1 or self.disc_batch_size < 1 or min(self.disc_hidden_sizes, default=0) < 1:
            raise ConfigError("apr.disc_updates, apr.disc_batch_size and apr.disc_hidden_sizes must be >= 1")


_SMALL = {"disc_hidden_sizes": (256, 128), "disc_batch_size": 256}


def load_expert_transitions(path: str | Path) -> torch.Tensor:
    """The pooled (both hands) reference transitions as an (M, 82) float32 tensor."""
    transitions, _meta = load_reference(path)
    arr = np.asarray(transitions, dtype=np.float32).reshape(-1, TRANSITION_DIM)
    if arr.shape[0] == 0:
        raise ConfigError(f"reference dataset {path} holds no transitions")
    return torch.from_numpy(arr)


class AdversarialPostureRegularization(Method):
    """r_aux = r^S from D_φ, trained once per rollout on reference vs replayed policy transitions."""

    name = "apr"
    label = "Ours (APR)"
    Settings = AprSettings
    role = "ours"
    needs_features = True
    needs_reference = True
    presets: Mapping[str, AprSettings] = {
        "cpu": AprSettings(**_SMALL, replay_size=20_000),
        "demo": AprSettings(**_SMALL, replay_size=10_000),
        "smoke": AprSettings(
            disc_hidden_sizes=(64, 32), disc_updates=2, disc_batch_size=64, replay_size=1_000
        ),
    }

    def __init__(self, settings: AprSettings, context: MethodContext) -> None:
        super().__init__(settings, context)
        cfg, device = context.config, context.device
        expert = load_expert_transitions(cfg.reference)
        self.expert, self.expert_holdout = split_holdout(
            expert, settings.disc_holdout_fraction, torch.Generator().manual_seed(cfg.seed)
        )
        self.disc = Discriminator(TRANSITION_DIM, settings.disc_hidden_sizes).to(device)
        if settings.disc_input_norm == "expert":
            self.disc.set_input_normalization(self.expert.mean(0).to(device), self.expert.std(0).to(device))
        self.disc_opt = torch.optim.Adam(self.disc.parameters(), lr=settings.disc_learning_rate, fused=True)
        self.replay = ReplayBuffer(settings.replay_size, TRANSITION_DIM)
        self.transitions: torch.Tensor | None = None  # (T, N, 2, 82) of the last rollout

    def aux_weight(self) -> float:
        return self.settings.w_style

    def update(self, storage: RolloutStorage) -> dict[str, float]:
        s = self.settings
        self.transitions = hand_transitions(storage.phi, storage.phi_next)  # (T, N, 2, 82)
        self.replay.add(self.transitions.reshape(-1, TRANSITION_DIM))
        self.disc.train()
        stats = apr_update(
            self.disc, self.disc_opt, self.expert, self.replay, generator=self.context.generator,
            updates=s.disc_updates, batch_size=s.disc_batch_size, w_gp=s.w_gp,
        )  # fmt: skip
        storage.r_aux[:], logits = rollout_style_rewards(self.disc, self.transitions, s.style_lambda)
        return stats | {"d_rollout": float(logits.mean())}

    def iteration_scalars(self, storage: RolloutStorage, stats: Mapping[str, float]) -> dict[str, float]:
        return {
            "charts/reward_style": float(storage.r_aux.mean()),
            "losses/disc_loss": stats["loss"],
            "losses/disc_lsgan": stats["lsgan"],
            "losses/grad_penalty": stats["gp"],
            "charts/d_expert": stats["d_expert"],
            "charts/d_policy": stats["d_policy"],
            "charts/d_rollout": stats["d_rollout"],
        }

    @torch.no_grad()
    def evaluation_scalars(self, logger: Any, global_step: int) -> dict[str, float]:
        """D on the held-out reference vs this rollout's transitions; the top-5 tells as text."""
        if self.transitions is None or not len(self.expert_holdout):
            return {}
        diag, tells = discriminator_diagnostics(
            self.disc, self.expert_holdout, self.transitions.reshape(-1, TRANSITION_DIM)
        )
        logger.writer.add_text("apr_diag/tells", ", ".join(f"{n}: {v:.2f}" for n, v in tells), global_step)
        return {f"apr_diag/{k}": v for k, v in diag.items()} | {
            f"apr_diag/separation_top{i + 1}": v for i, (_, v) in enumerate(tells)
        }

    def state_dict(self) -> dict[str, Any]:
        # The keys checkpoints had at their top level before methods were objects: old runs resume.
        return {
            "disc": self.disc.state_dict(),
            "disc_optimizer": self.disc_opt.state_dict(),
            "replay": self.replay.state_dict(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.disc.load_state_dict(state["disc"])
        self.disc_opt.load_state_dict(state["disc_optimizer"])
        self.replay.load_state_dict(state["replay"])
