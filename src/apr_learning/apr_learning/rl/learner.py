"""Everything a training run learns or samples with, built from its config, saved and restored whole.

The actor-critic and its Adam, the discriminator and its Adam, the policy-transition replay, the
reference transitions (and the held-out slice D never trains on, for its diagnostics) and the
minibatch generator. ``state`` / ``restore`` are the checkpoint's contents, so ``--resume``
continues the same schedule.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from apr_learning.dataset.build import load_reference
from apr_learning.rl.checkpoint import load_training_checkpoint, rng_state, set_rng_state
from apr_learning.rl.config import ConfigError, TrainConfig
from apr_learning.rl.disc_diagnostics import split_holdout
from apr_learning.rl.discriminator import TRANSITION_DIM, Discriminator
from apr_learning.rl.policy import ActorCritic
from apr_learning.rl.replay import ReplayBuffer


def load_expert_transitions(path: str | Path) -> torch.Tensor:
    """The pooled (both hands) reference transitions D as an (M, 82) float32 tensor."""
    transitions, _meta = load_reference(path)
    arr = np.asarray(transitions, dtype=np.float32).reshape(-1, TRANSITION_DIM)
    if arr.shape[0] == 0:
        raise ConfigError(f"reference dataset {path} holds no transitions")
    return torch.from_numpy(arr)


@dataclass
class Learner:
    """The networks, optimisers, buffers and sampling generator of one run."""

    agent: ActorCritic
    optimizer: torch.optim.Optimizer
    disc: Discriminator
    disc_opt: torch.optim.Optimizer
    replay: ReplayBuffer
    expert: torch.Tensor  # (M, 82), what D trains on
    expert_holdout: torch.Tensor  # (M_h, 82), what D's diagnostics test on
    sample_gen: torch.Generator  # minibatch / replay sampling

    @classmethod
    def build(cls, cfg: TrainConfig, obs_dim: int, act_dim: int, device: torch.device) -> Learner:
        use_apr = cfg.method == "apr"
        expert = load_expert_transitions(cfg.reference) if use_apr else torch.zeros(0, TRANSITION_DIM)
        expert, holdout = split_holdout(
            expert, cfg.disc_holdout_fraction if use_apr else 0.0, torch.Generator().manual_seed(cfg.seed)
        )
        agent = ActorCritic(obs_dim, act_dim, cfg.hidden_sizes, cfg.init_log_std, cfg.normalize_obs).to(
            device
        )
        disc = Discriminator(TRANSITION_DIM, cfg.disc_hidden_sizes).to(device)
        if use_apr and cfg.disc_input_norm == "expert":
            disc.set_input_normalization(expert.mean(0).to(device), expert.std(0).to(device))
        return cls(
            agent=agent,
            # fused: one kernel over all parameters instead of ~8 tensor ops each (Adam was ~25 % of
            # a PPO update on the paper's nets on a CPU); the same update rule.
            optimizer=torch.optim.Adam(agent.parameters(), lr=cfg.learning_rate, eps=1e-5, fused=True),
            disc=disc,
            disc_opt=torch.optim.Adam(disc.parameters(), lr=cfg.disc_learning_rate, fused=True),
            replay=ReplayBuffer(cfg.replay_size, TRANSITION_DIM),
            expert=expert,
            expert_holdout=holdout,
            sample_gen=torch.Generator().manual_seed(cfg.seed),
        )

    def state(self) -> dict[str, Any]:
        """The learned and sampled state (the checkpoint adds iteration, config and scalars)."""
        return {
            "agent": self.agent.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "disc": self.disc.state_dict(),
            "disc_optimizer": self.disc_opt.state_dict(),
            "replay": self.replay.state_dict(),
            "sample_generator": self.sample_gen.get_state(),
            "rng": rng_state(),
        }

    def restore(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`state` (also sets the global RNGs)."""
        self.agent.load_state_dict(state["agent"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.disc.load_state_dict(state["disc"])
        self.disc_opt.load_state_dict(state["disc_optimizer"])
        self.replay.load_state_dict(state["replay"])
        self.sample_gen.set_state(state["sample_generator"])
        set_rng_state(state["rng"])

    def resume(self, path: Path | None) -> tuple[int, float]:
        """Restore the checkpoint at ``path`` (``find_resume_checkpoint``, read as data); (iterations
        done, best F1), or (0, -1) for None."""
        if path is None:
            return 0, -1.0
        state = load_training_checkpoint(path)  # on CPU: RNG states must stay CPU tensors
        self.restore(state)
        return int(state["iteration"]), float(state["best_f1"])

    def set_learning_rate(self, cfg: TrainConfig, iteration: int) -> float:
        """The paper's exponential decay per iteration; returns the rate set."""
        lr = cfg.learning_rate * cfg.lr_decay**iteration
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        return lr
