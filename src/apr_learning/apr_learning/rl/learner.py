"""Everything a training run learns or samples with, built from its config, saved and restored whole.

The actor-critic and its Adam, the run's method (``apr_learning.methods``: APR's discriminator, its
Adam, replay and reference sets live there) and the minibatch generator the two share. ``state`` /
``restore`` are the checkpoint's contents, so ``--resume`` continues the same schedule.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from apr_learning.methods import Method, MethodContext, method_class
from apr_learning.rl.checkpoint import CheckpointError, load_training_checkpoint, rng_state, set_rng_state
from apr_learning.rl.config import TrainConfig
from apr_learning.rl.policy import ActorCritic


@dataclass
class Learner:
    """The networks, optimisers, the method and the sampling generator of one run."""

    agent: ActorCritic
    optimizer: torch.optim.Optimizer
    method: Method
    sample_gen: torch.Generator  # minibatch / replay sampling

    @classmethod
    def build(cls, cfg: TrainConfig, obs_dim: int, act_dim: int, device: torch.device) -> Learner:
        p = cfg.policy
        agent = ActorCritic(obs_dim, act_dim, p.hidden_sizes, p.init_log_std, p.normalize_obs).to(device)
        sample_gen = torch.Generator().manual_seed(cfg.seed)
        method = method_class(cfg.method)(cfg.method_settings, MethodContext(cfg, device, sample_gen))
        # fused: one kernel over all parameters instead of ~8 tensor ops each (Adam was ~25 % of a PPO
        # update on the paper's nets on a CPU); the same update rule.
        optimizer = torch.optim.Adam(agent.parameters(), lr=cfg.ppo.learning_rate, eps=1e-5, fused=True)
        return cls(agent=agent, optimizer=optimizer, method=method, sample_gen=sample_gen)

    def state(self) -> dict[str, Any]:
        """The learned and sampled state (the checkpoint adds iteration, config and scalars)."""
        return {
            "agent": self.agent.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "method": self.method.state_dict(),
            "sample_generator": self.sample_gen.get_state(),
            "rng": rng_state(),
        }

    def restore(self, state: Mapping[str, Any]) -> None:
        """Inverse of :meth:`state` (also sets the global RNGs). A checkpoint written before methods
        were objects has the method's state (APR's ``disc``, ``disc_optimizer``, ``replay``) at its
        top level: the method reads it from there."""
        self.agent.load_state_dict(state["agent"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.method.load_state_dict(state["method"] if "method" in state else state)
        self.sample_gen.set_state(state["sample_generator"])
        set_rng_state(state["rng"])

    def resume(self, path: Path | None) -> tuple[int, float]:
        """Restore the checkpoint at ``path`` (``find_resume_checkpoint``, read as data); (iterations
        done, best F1), or (0, -1) for None."""
        if path is None:
            return 0, -1.0
        state = load_training_checkpoint(path)  # on CPU: RNG states must stay CPU tensors
        try:
            self.restore(state)
        except (KeyError, RuntimeError, ValueError) as exc:
            raise CheckpointError(
                f"checkpoint {path} does not fit this run's {self.method.name} method and networks "
                f"({type(exc).__name__}: {exc}); resume with the config it was written with"
            ) from exc
        return int(state["iteration"]), float(state["best_f1"])

    def set_learning_rate(self, cfg: TrainConfig, iteration: int) -> float:
        """The paper's exponential decay per iteration; returns the rate set."""
        lr = cfg.ppo.learning_rate * cfg.ppo.lr_decay**iteration
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        return lr
