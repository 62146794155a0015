"""The TensorBoard scalars of a training iteration and of its periodic deterministic evaluation.

Tags: ``charts/*`` (rewards, F1, speed, phase times, evaluation metrics), ``losses/*`` (PPO losses)
and each method's own (``Method.iteration_scalars`` / ``evaluation_scalars``: for APR, D's losses
and, at each evaluation, ``apr_diag/*`` and the text ``apr_diag/tells``).
"""

from __future__ import annotations

from typing import Any

import torch

from apr_learning.methods import Method
from apr_learning.rl.collect import RolloutStats
from apr_learning.rl.config import TrainConfig
from apr_learning.rl.storage import RolloutStorage
from apr_learning.rl.tb import Logger


def iteration_scalars(
    cfg: TrainConfig,
    rollout: RolloutStats,
    storage: RolloutStorage,
    rewards: torch.Tensor,
    ppo_stats: dict[str, float],
    method_scalars: dict[str, float],
    lr: float,
    times: tuple[float, float, float],
) -> dict[str, float]:
    """Scalars of one iteration; ``times`` = (rollout, method update, PPO update) seconds."""
    t_rollout, t_method, t_ppo = times
    scalars = {
        "charts/f1_train": rollout.f1,
        "charts/reward_total": float(rewards.mean()),
        "charts/reward_task": float(storage.r_task.mean()),
        "charts/learning_rate": lr,
        "charts/env_fps": cfg.batch_size / max(t_rollout, 1e-9),
        "charts/sps": cfg.batch_size / max(t_rollout + t_method + t_ppo, 1e-9),
        "charts/time_rollout": t_rollout,
        "charts/time_disc": t_method,  # the tag of APR's D step, kept for old runs' curves
        "charts/time_ppo": t_ppo,
        **{f"charts/reward_{k}": v for k, v in rollout.reward_terms.items()},
        **{f"losses/{k}": v for k, v in ppo_stats.items()},
        **method_scalars,
    }
    if rollout.episode_returns:
        scalars["charts/episodic_return"] = sum(rollout.episode_returns) / len(rollout.episode_returns)
    return scalars


def evaluation_scalars(
    ev: dict[str, float], method: Method, logger: Logger, global_step: int
) -> dict[str, Any]:
    """``charts/{f1,return,cpsi,bse,fac}_eval`` of the evaluation ``ev``, and the method's own
    (for APR, D's diagnostics on the held-out reference vs this rollout's transitions)."""
    scalars = {"charts/f1_eval": ev["f1"], "charts/return_eval": ev["return"]}
    scalars |= {f"charts/{m}_eval": ev[m] for m in ("cpsi", "bse", "fac")}
    return scalars | method.evaluation_scalars(logger, global_step)


def progress_postfix(scalars: dict[str, float]) -> dict[str, str]:
    """What the progress bar shows: the latest F1 (evaluation if there was one) and env steps/s."""
    f1 = scalars.get("charts/f1_eval", scalars["charts/f1_train"])
    return {"f1": f"{f1:.3f}", "fps": f"{scalars['charts/env_fps']:.0f}"}
