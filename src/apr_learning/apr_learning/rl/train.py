"""Residual PPO with a posture method: APR (the paper's), PianoMime tracking, task only, or your own.

``train()`` reads top to bottom in the paper's order ("Alternating optimisation loop"):
  1. rollout collection in N parallel envs, storing each hand's Φ(s_t), Φ(s_t+1) when the method
     needs them, and its per-step auxiliary reward when it has one (``collect``);
  2. the method's update: for APR, transitions -> replay buffer, discriminator minibatch steps
     (Eq. lsgan + GP), style rewards for the rollout (Eq. style_reward, style_combined)
     (``apr_learning.methods``);
  3. hybrid reward (Eq. total_reward), GAE recomputed with it, PPO update (Eq. ppo) (``gae``, ``ppo``).
The run's pieces (envs, learner, storage, logger, checkpoints) are a ``TrainingRun``; the command
line is ``train_cli``; logging lives in ``train_logging``, Ctrl-C handling in ``stop_signal``.

  python -m apr_learning.train --song stan --method apr --reference ref.npz --out runs/NAME \
      [--preset smoke|demo|cpu|paper|gpu] [--set ppo.num_envs=8] [--resume runs/NAME]
"""

from __future__ import annotations

import os
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from apr_sim.env.vec_protocol import VecEnv
from tqdm import tqdm

from apr_learning.eval.task_metrics import per_step_prf
from apr_learning.rl.apr import total_reward
from apr_learning.rl.checkpoint import find_resume_checkpoint, save_checkpoint
from apr_learning.rl.collect import EnvCursor, collect_rollout
from apr_learning.rl.config import ConfigError, TrainConfig, save_config
from apr_learning.rl.config_tree import to_dict
from apr_learning.rl.device import resolve_device
from apr_learning.rl.export import export_policy
from apr_learning.rl.gae import compute_gae
from apr_learning.rl.learner import Learner
from apr_learning.rl.policy import ActorCritic
from apr_learning.rl.ppo import ppo_update
from apr_learning.rl.stop_signal import StopOnSignal
from apr_learning.rl.storage import RolloutStorage
from apr_learning.rl.tb import Logger
from apr_learning.rl.train_logging import evaluation_scalars, iteration_scalars, progress_postfix

_WORKER_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def make_envs(cfg: TrainConfig):
    """(vectorised training envs on cfg.workers processes, single evaluation env) for cfg.song."""
    from apr_sim.env.piano_env import PianoEnv
    from apr_sim.vec.vec_env import VecPianoEnv

    # One MuJoCo env per core is the parallelism: BLAS/OpenMP pools inside each worker would only
    # oversubscribe the cores (workers inherit the environment when they start).
    saved = {k: os.environ.get(k) for k in _WORKER_THREAD_VARS}
    os.environ.update(dict.fromkeys(_WORKER_THREAD_VARS, "1"))
    try:
        envs = VecPianoEnv(cfg.song, cfg.ppo.num_envs, cfg.workers, cfg.songs_dir, config=cfg.env)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return envs, PianoEnv(cfg.song, songs_dir=cfg.songs_dir, config=cfg.env)


@torch.no_grad()
def evaluate(agent: ActorCritic, env, cfg: TrainConfig, device: torch.device, seed: int) -> dict[str, float]:
    """Deterministic episodes (mean residual): key F1, task return and cPSI/BSE/FAC, scored on the
    control steps as ``apr_learning.eval.evaluate``'s tables score them (the reset frame excluded)."""
    from apr_sim.env.episode import play

    from apr_learning.eval.naturalness import naturalness_from_hand_joints

    clip = cfg.policy.clip_action

    def policy(obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(obs, dtype=torch.float32, device=device)[None]
        return agent.mean_action(x).clamp(-clip, clip)[0].cpu().numpy()

    f1s, returns, nat = [], [], []
    for ep in range(cfg.eval.episodes):
        episode = play(env, policy, seed=seed + ep, max_steps=cfg.eval.max_steps)
        _, _, f1 = per_step_prf(episode.stacked("key_activation"), episode.stacked("goal_keys"))
        f1s.append(float(f1.mean()))
        returns.append(episode.task_return)
        nat.append(naturalness_from_hand_joints(episode.stacked("hand_joints")))
    out = {"f1": float(np.mean(f1s)), "return": float(np.mean(returns))}
    out |= {m: float(np.mean([n[m] for n in nat])) for m in ("cpsi", "bse", "fac")}
    return out


def seed_everything(seed: int) -> None:
    """Python, numpy, torch; deterministic CPU kernels."""
    random.seed(seed)
    np.random.seed(seed)  # noqa: NPY002 - third-party code may draw from it
    torch.manual_seed(seed)


@dataclass
class TrainingRun:
    """One run's pieces, opened by ``open``: envs, learner, rollout storage, logger, checkpoints."""

    cfg: TrainConfig
    run_dir: Path
    device: torch.device
    learner: Learner
    envs: VecEnv
    eval_env: Any
    own_envs: bool
    storage: RolloutStorage
    cursor: EnvCursor
    logger: Logger
    start_iter: int
    best_f1: float
    saved_iter: int = 0
    meta: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def open(
        cls, cfg: TrainConfig, run_dir: str | Path, resume: bool, envs: VecEnv | None, eval_env: Any
    ) -> TrainingRun:
        run_dir = Path(run_dir)
        save_config(cfg.validate(), run_dir)
        device = resolve_device(cfg.run.device)
        seed_everything(cfg.seed)
        # Before any env worker starts: a checkpoint that is not plain data is refused right here.
        resume_from = find_resume_checkpoint(run_dir) if resume else None
        own_envs = envs is None
        envs, eval_env = make_envs(cfg) if own_envs else (envs, eval_env)
        if envs.num_envs != cfg.ppo.num_envs:
            raise ConfigError(
                f"given envs hold {envs.num_envs} envs but the config asks for {cfg.ppo.num_envs}"
            )
        obs_dim, act_dim = int(envs.observation_dim), int(envs.action_dim)
        learner = Learner.build(cfg, obs_dim, act_dim, device)
        start_iter, best_f1 = learner.resume(resume_from)
        logger = Logger(run_dir / "tb", purge_step=start_iter * cfg.batch_size + 1 if start_iter else None)
        storage = RolloutStorage.zeros(cfg.ppo.num_steps, cfg.ppo.num_envs, obs_dim, act_dim)
        # Envs restart on resume (MuJoCo states are not checkpointed); the reset seed depends on the
        # iteration so a resumed run never replays its first episodes.
        reset_seed = cfg.seed + 10_007 * start_iter
        cursor = EnvCursor.reset(envs, reset_seed, need_features=learner.method.needs_features)
        storage = storage.to(cursor.obs.device)  # batched worlds on `device`: the rollout stays there
        meta = dict(config=cfg.to_dict(), obs_dim=obs_dim, act_dim=act_dim, env_config=to_dict(cfg.env))
        return cls(cfg, run_dir, device, learner, envs, eval_env, own_envs, storage, cursor, logger,
                   start_iter, best_f1, saved_iter=start_iter, meta=meta)  # fmt: skip

    def checkpoint(self, done_iters: int, scalars: dict[str, float], best: bool = False) -> None:
        state = self.meta | self.learner.state() | {"iteration": done_iters, "best_f1": self.best_f1}
        save_checkpoint(
            self.run_dir, state | {"scalars": scalars}, best=best, keep=self.cfg.run.keep_checkpoints
        )
        self.saved_iter = done_iters

    def finish_iteration(
        self, done_iters: int, scalars: dict[str, float], stopping: bool
    ) -> dict[str, float]:
        """Evaluate (every ``eval.every`` and at the end), log, checkpoint; the scalars logged."""
        cfg, global_step = self.cfg, done_iters * self.cfg.batch_size
        last, is_best = done_iters == cfg.ppo.num_iterations, False
        if done_iters % cfg.eval.every == 0 or last:
            ev = evaluate(self.learner.agent, self.eval_env, cfg, self.device, seed=cfg.seed + 999)
            scalars |= evaluation_scalars(ev, self.learner.method, self.logger, global_step)
            is_best, self.best_f1 = ev["f1"] > self.best_f1, max(self.best_f1, ev["f1"])
        self.logger.log(scalars, global_step)
        if done_iters % cfg.run.checkpoint_every == 0 or is_best or last or stopping:
            self.checkpoint(done_iters, scalars, best=is_best)
        return scalars

    def close(self) -> None:
        self.logger.close()
        if self.own_envs:
            self.envs.close()


def train(
    cfg: TrainConfig, run_dir: str | Path, resume: bool = False, progress: bool = True,
    envs: VecEnv | None = None, eval_env: Any = None,
) -> dict[str, Any]:  # fmt: skip
    """Run (or continue) one training run in ``run_dir``; returns the last iteration's scalars.

    ``envs``/``eval_env`` (a VecPianoEnv and a PianoEnv built for cfg's song and env config) may be
    passed in to reuse worker processes across runs (tests, benchmarks); they are reset here and
    left open. By default they are built from cfg and closed at the end.
    """
    run = TrainingRun.open(cfg, run_dir, resume, envs, eval_env)
    learner, storage, ppo = run.learner, run.storage, cfg.ppo
    agent, method = learner.agent, learner.method
    scalars: dict[str, Any] = {}
    bar = tqdm(
        total=ppo.num_iterations,
        initial=run.start_iter,
        disable=not progress,
        desc=f"{cfg.method}:{cfg.song}",
    )
    try:
        with StopOnSignal() as stop:
            for iteration in range(run.start_iter, ppo.num_iterations):
                lr = learner.set_learning_rate(cfg, iteration)

                # ---- 1. rollout collection -----------------------------------------------------------
                t0 = time.perf_counter()
                agent.eval()
                rollout = collect_rollout(run.envs, agent, storage, run.cursor, cfg, run.device, stop, method)
                if rollout.interrupted:  # Ctrl-C mid-rollout: keep the last completed iteration
                    if run.saved_iter < iteration:
                        run.checkpoint(iteration, scalars)
                    break

                # ---- 2. the method's update (APR: replay <- transitions; D steps; style rewards) ------
                t1 = time.perf_counter()
                method_stats = method.update(storage)

                # ---- 3. hybrid reward, GAE recomputed with it, PPO update ----------------------------
                t2 = time.perf_counter()
                rewards = total_reward(storage.r_task, storage.r_aux, ppo.w_task, method.aux_weight())
                advantages, returns = compute_gae(
                    rewards, storage.values, storage.dones, rollout.next_value, ppo.gamma, ppo.gae_lambda
                )
                batch = storage.ppo_batch(advantages, returns, run.device)
                agent.train()
                ppo_stats = ppo_update(agent, learner.optimizer, batch, generator=learner.sample_gen,
                                       **ppo.update_settings())  # fmt: skip
                # Normalise with statistics the PPO update did not see change mid-update: fold this
                # rollout's observations in afterwards (the next rollout uses them).
                if cfg.policy.normalize_obs:
                    agent.obs_norm.update(batch.obs)

                # ---- logging, evaluation, checkpoints ------------------------------------------------
                times = (t1 - t0, t2 - t1, time.perf_counter() - t2)
                own = method.iteration_scalars(storage, method_stats)
                scalars = iteration_scalars(cfg, rollout, storage, rewards, ppo_stats, own, lr, times)
                scalars = run.finish_iteration(iteration + 1, scalars, stopping=stop())
                bar.set_postfix(progress_postfix(scalars))
                bar.update(1)
                if stop():
                    break
            else:  # the song's last iteration: the deployable policy next to the checkpoints
                final = {"iteration": ppo.num_iterations, "best_f1": run.best_f1}
                export_policy(agent.cpu(), cfg, run.run_dir / "policy.pt", final)
    finally:
        bar.close()
        run.close()
    return scalars


def main(argv: list[str] | None = None) -> int:
    """CLI entry point (``train_cli``: the flags, ``--config``, ``--set`` and ``--resume``)."""
    from apr_learning.rl.train_cli import run_from_cli

    return run_from_cli(argv, train)
