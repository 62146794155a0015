"""The TensorBoard scalars of a training iteration and of its periodic deterministic evaluation.

Tags: ``charts/*`` (rewards, F1, speed, phase times, evaluation metrics), ``losses/*`` (PPO and D
losses) and, for APR runs at each evaluation, ``apr_diag/*`` (D on held-out reference vs this
rollout's policy transitions, the top-5 separating Φ dimensions) plus the text ``apr_diag/tells``.
"""

from __future__ import annotations

from typing import Any

import torch

from apr_learning.rl.collect import RolloutStats, RolloutStorage
from apr_learning.rl.config import TrainConfig
from apr_learning.rl.disc_diagnostics import discriminator_diagnostics
from apr_learning.rl.discriminator import TRANSITION_DIM
from apr_learning.rl.learner import Learner
from apr_learning.rl.tb import Logger


def iteration_scalars(
    cfg: TrainConfig,
    rollout: RolloutStats,
    storage: RolloutStorage,
    rewards: torch.Tensor,
    ppo_stats: dict[str, float],
    disc_stats: dict[str, float],
    lr: float,
    times: tuple[float, float, float],
) -> dict[str, float]:
    """Scalars of one iteration; ``times`` = (rollout, APR update, PPO update) seconds."""
    t_rollout, t_disc, t_ppo = times
    scalars = {
        "charts/f1_train": rollout.f1,
        "charts/reward_total": float(rewards.mean()),
        "charts/reward_task": float(storage.r_task.mean()),
        "charts/learning_rate": lr,
        "charts/env_fps": cfg.batch_size / max(t_rollout, 1e-9),
        "charts/sps": cfg.batch_size / max(t_rollout + t_disc + t_ppo, 1e-9),
        "charts/time_rollout": t_rollout,
        "charts/time_disc": t_disc,
        "charts/time_ppo": t_ppo,
        **{f"charts/reward_{k}": v for k, v in rollout.reward_terms.items()},
        **{f"losses/{k}": v for k, v in ppo_stats.items()},
    }
    if cfg.method == "apr":
        scalars["charts/reward_style"] = float(storage.r_aux.mean())
        scalars |= {
            "losses/disc_loss": disc_stats["loss"],
            "losses/disc_lsgan": disc_stats["lsgan"],
            "losses/grad_penalty": disc_stats["gp"],
            "charts/d_expert": disc_stats["d_expert"],
            "charts/d_policy": disc_stats["d_policy"],
            "charts/d_rollout": disc_stats["d_rollout"],
        }
    elif cfg.method == "pianomime":
        scalars["charts/reward_tracking"] = float(storage.r_aux.mean())
    if rollout.episode_returns:
        scalars["charts/episodic_return"] = sum(rollout.episode_returns) / len(rollout.episode_returns)
    return scalars


@torch.no_grad()
def evaluation_scalars(
    ev: dict[str, float],
    learner: Learner,
    transitions: torch.Tensor | None,
    logger: Logger,
    global_step: int,
    use_apr: bool,
) -> dict[str, Any]:
    """``charts/{f1,return,cpsi,bse,fac}_eval`` of the evaluation ``ev``; for APR also D's
    diagnostics on the held-out reference vs this rollout's ``transitions`` (the tells go to
    TensorBoard as text)."""
    scalars = {"charts/f1_eval": ev["f1"], "charts/return_eval": ev["return"]}
    scalars |= {f"charts/{m}_eval": ev[m] for m in ("cpsi", "bse", "fac")}
    if use_apr and transitions is not None and len(learner.expert_holdout):
        diag, tells = discriminator_diagnostics(
            learner.disc, learner.expert_holdout, transitions.reshape(-1, TRANSITION_DIM)
        )
        scalars |= {f"apr_diag/{k}": v for k, v in diag.items()}
        scalars |= {f"apr_diag/separation_top{i + 1}": v for i, (_, v) in enumerate(tells)}
        logger.writer.add_text("apr_diag/tells", ", ".join(f"{n}: {v:.2f}" for n, v in tells), global_step)
    return scalars


def progress_postfix(scalars: dict[str, float]) -> dict[str, str]:
    """What the progress bar shows: the latest F1 (evaluation if there was one) and env steps/s."""
    f1 = scalars.get("charts/f1_eval", scalars["charts/f1_train"])
    return {"f1": f"{f1:.3f}", "fps": f"{scalars['charts/env_fps']:.0f}"}
