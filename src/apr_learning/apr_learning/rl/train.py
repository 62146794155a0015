"""Residual PPO with Adversarial Posture Regularization (and the PianoMime / task-only baselines).

``train()`` reads top to bottom in the paper's order ("Alternating optimisation loop"):
  1. rollout collection in N parallel envs, storing each hand's Φ(s_t), Φ(s_t+1) (``collect``);
  2. APR update: transitions -> replay buffer, discriminator minibatch steps (Eq. lsgan + GP),
     style rewards for the rollout (Eq. style_reward, style_combined) (``apr``);
  3. hybrid reward (Eq. total_reward), GAE recomputed with it, PPO update (Eq. ppo) (``gae``, ``ppo``).
The networks, optimisers and buffers are a ``learner.Learner``; logging lives in ``train_logging``,
checkpoints in ``checkpoint``, Ctrl-C handling in ``stop_signal``.

  python -m apr_learning.train --song stan --method apr --reference ref.npz --out runs/NAME \
      [--preset smoke|demo|cpu|paper] [--songs-dir D] [--resume runs/NAME] [--seed S] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import os
import random
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from apr_learning.dataset.build import ReferenceDatasetError
from apr_learning.eval.task_metrics import per_step_prf
from apr_learning.rl.apr import apr_update, rollout_style_rewards, total_reward
from apr_learning.rl.checkpoint import CheckpointError, find_resume_checkpoint, save_checkpoint
from apr_learning.rl.collect import EnvCursor, RolloutStorage, collect_rollout
from apr_learning.rl.collect_device import DeviceCursor, collect_rollout_device
from apr_learning.rl.config import PRESETS, ConfigError, TrainConfig, load_config, make_config, save_config
from apr_learning.rl.device import resolve_device
from apr_learning.rl.discriminator import TRANSITION_DIM, hand_transitions
from apr_learning.rl.export import export_policy
from apr_learning.rl.gae import compute_gae
from apr_learning.rl.learner import Learner
from apr_learning.rl.policy import ActorCritic
from apr_learning.rl.ppo import ppo_update
from apr_learning.rl.stop_signal import StopOnSignal
from apr_learning.rl.tb import Logger
from apr_learning.rl.train_logging import evaluation_scalars, iteration_scalars, progress_postfix

_WORKER_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def make_envs(cfg: TrainConfig):
    """(vectorised training envs on cfg.workers processes, single evaluation env) for cfg.song."""
    from apr_sim.env.piano_env import PianoEnv
    from apr_sim.vec.vec_env import VecPianoEnv

    env_cfg = cfg.env_config()
    # One MuJoCo env per core is the parallelism: BLAS/OpenMP pools inside each worker would only
    # oversubscribe the cores (workers inherit the environment when they start).
    saved = {k: os.environ.get(k) for k in _WORKER_THREAD_VARS}
    os.environ.update(dict.fromkeys(_WORKER_THREAD_VARS, "1"))
    try:
        envs = VecPianoEnv(
            cfg.song, num_envs=cfg.num_envs, num_workers=cfg.workers, songs_dir=cfg.songs_dir, config=env_cfg
        )
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return envs, PianoEnv(cfg.song, songs_dir=cfg.songs_dir, config=env_cfg)


@torch.no_grad()
def evaluate(agent: ActorCritic, env, cfg: TrainConfig, device: torch.device, seed: int) -> dict[str, float]:
    """Deterministic episodes (mean residual): key F1, task return and cPSI/BSE/FAC, scored on the
    control steps as ``apr_learning.eval.evaluate``'s tables score them (the reset frame excluded)."""
    from apr_sim.env.episode import play

    from apr_learning.eval.naturalness import naturalness_from_hand_joints

    def policy(obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(obs, dtype=torch.float32, device=device)[None]
        return agent.mean_action(x).clamp(-cfg.clip_action, cfg.clip_action)[0].cpu().numpy()

    f1s, returns, nat = [], [], []
    for ep in range(cfg.eval_episodes):
        episode = play(env, policy, seed=seed + ep, max_steps=cfg.eval_max_steps)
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


def train(
    cfg: TrainConfig,
    run_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    envs: Any = None,
    eval_env: Any = None,
) -> dict[str, Any]:
    """Run (or continue) one training run in ``run_dir``; returns the last iteration's scalars.

    ``envs``/``eval_env`` (a VecPianoEnv and a PianoEnv built for cfg's song and env config) may be
    passed in to reuse worker processes across runs (tests, benchmarks); they are reset here and
    left open. By default they are built from cfg and closed at the end.
    """
    run_dir = Path(run_dir)
    save_config(cfg.validate(), run_dir)
    device = resolve_device(cfg.device)
    seed_everything(cfg.seed)
    # Before any env worker starts: a checkpoint that is not plain data is refused right here.
    resume_from = find_resume_checkpoint(run_dir) if resume else None
    use_apr, own_envs = cfg.method == "apr", envs is None
    envs, eval_env = make_envs(cfg) if own_envs else (envs, eval_env)
    if envs.num_envs != cfg.num_envs:
        raise ConfigError(f"given envs hold {envs.num_envs} envs but the config asks for {cfg.num_envs}")
    obs_dim, act_dim = int(envs.observation_dim), int(envs.action_dim)
    learner = Learner.build(cfg, obs_dim, act_dim, device)
    agent = learner.agent
    start_iter, best_f1 = learner.resume(resume_from)
    logger = Logger(run_dir / "tb", purge_step=start_iter * cfg.batch_size + 1 if start_iter else None)
    storage = RolloutStorage.zeros(cfg.num_steps, cfg.num_envs, obs_dim, act_dim)
    # Envs restart on resume (MuJoCo states are not checkpointed); the reset seed depends on the
    # iteration so a resumed run never replays its first episodes.
    reset_seed = cfg.seed + 10_007 * start_iter
    on_device = hasattr(envs, "step_tensors")  # batched worlds on `device`: the rollout stays there
    if on_device:
        storage = storage.to(device)
        cursor = DeviceCursor.reset(envs, reset_seed, need_features=use_apr)
        collect = collect_rollout_device
    else:
        cursor = EnvCursor.reset(envs, reset_seed, need_features=use_apr)
        collect = collect_rollout
    meta = dict(config=cfg.to_dict(), obs_dim=obs_dim, act_dim=act_dim, env_config=cfg.env_config_dict())

    def checkpoint(done_iters: int, scalars: dict[str, float], best: bool = False) -> None:
        state = meta | learner.state() | {"iteration": done_iters, "best_f1": best_f1, "scalars": scalars}
        save_checkpoint(run_dir, state, best=best, keep=cfg.keep_checkpoints)

    saved_iter, scalars = start_iter, {}
    bar = tqdm(
        total=cfg.num_iterations, initial=start_iter, disable=not progress, desc=f"{cfg.method}:{cfg.song}"
    )
    try:
        with StopOnSignal() as stop:
            for iteration in range(start_iter, cfg.num_iterations):
                lr = learner.set_learning_rate(cfg, iteration)

                # ---- 1. rollout collection ---------------------------------------------------------
                t0 = time.perf_counter()
                agent.eval()
                rollout = collect(envs, agent, storage, cursor, cfg, device, stop)
                if rollout.interrupted:  # Ctrl-C mid-rollout: keep the last completed iteration
                    if saved_iter < iteration:
                        checkpoint(iteration, scalars)
                    break
                t_rollout = time.perf_counter() - t0

                # ---- 2. APR update: replay <- policy transitions; D steps; style rewards -------------
                t1 = time.perf_counter()
                disc_stats, transitions = {}, None
                if use_apr:
                    transitions = hand_transitions(storage.phi, storage.phi_next)  # (T, N, 2, 82)
                    learner.replay.add(transitions.reshape(-1, TRANSITION_DIM))
                    learner.disc.train()
                    disc_stats = apr_update(
                        learner.disc, learner.disc_opt, learner.expert, learner.replay,
                        generator=learner.sample_gen, **cfg.apr_settings(),
                    )  # fmt: skip
                    storage.r_aux[:], logits = rollout_style_rewards(
                        learner.disc, transitions, cfg.style_lambda
                    )
                    disc_stats["d_rollout"] = float(logits.mean())
                t_disc = time.perf_counter() - t1

                # ---- 3. hybrid reward, GAE recomputed with it, PPO update --------------------------
                t2 = time.perf_counter()
                rewards = total_reward(storage.r_task, storage.r_aux, cfg.w_task, cfg.aux_weight())
                advantages, returns = compute_gae(
                    rewards, storage.values, storage.dones, rollout.next_value, cfg.gamma, cfg.gae_lambda
                )
                batch = storage.ppo_batch(advantages, returns, device)
                agent.train()
                ppo_stats = ppo_update(
                    agent, learner.optimizer, batch, generator=learner.sample_gen, **cfg.ppo_settings()
                )
                # Normalise with statistics the PPO update did not see change mid-update: fold this
                # rollout's observations in afterwards (the next rollout uses them).
                if cfg.normalize_obs:
                    agent.obs_norm.update(batch.obs)
                t_ppo = time.perf_counter() - t2

                # ---- logging, evaluation, checkpoints ------------------------------------------------
                done_iters = iteration + 1
                global_step = done_iters * cfg.batch_size
                times = (t_rollout, t_disc, t_ppo)
                scalars = iteration_scalars(cfg, rollout, storage, rewards, ppo_stats, disc_stats, lr, times)
                last, is_best = done_iters == cfg.num_iterations, False
                if done_iters % cfg.eval_every == 0 or last:
                    ev = evaluate(agent, eval_env, cfg, device, seed=cfg.seed + 999)
                    scalars |= evaluation_scalars(ev, learner, transitions, logger, global_step, use_apr)
                    is_best, best_f1 = ev["f1"] > best_f1, max(best_f1, ev["f1"])
                logger.log(scalars, global_step)
                bar.set_postfix(progress_postfix(scalars))
                bar.update(1)
                if done_iters % cfg.checkpoint_every == 0 or is_best or last or stop():
                    checkpoint(done_iters, scalars, best=is_best)
                    saved_iter = done_iters
                if stop():
                    break
            else:  # the song's last iteration: the deployable policy next to the checkpoints
                final = {"iteration": cfg.num_iterations, "best_f1": best_f1}
                export_policy(agent.cpu(), cfg, run_dir / "policy.pt", final)
    finally:
        bar.close()
        logger.close()
        if own_envs:
            envs.close()
    return scalars


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The CLI of ``python -m apr_learning.train``: a few named flags, any TrainConfig field by
    ``--set key=value`` / ``--config run.yaml`` (precedence: preset < --config < flags < --set)."""
    from apr_learning.rl.train_cli import train_parser

    return train_parser(PRESETS).parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    from apr_learning.rl.train_cli import apply, backend_envs, load_config_file, parse_set

    args = parse_args(argv)
    overrides = {
        "num_iterations": args.iterations,
        "num_envs": args.num_envs,
        "num_workers": args.num_workers,
        "device": args.device,
        "env_backend": args.env_backend,
    }
    try:
        file_values = load_config_file(args.config) if args.config else {}
        set_values = parse_set(args.set)
    except ConfigError as exc:
        raise SystemExit(f"error: {exc}") from exc
    if args.resume:
        run_dir = Path(args.resume)
        try:
            cfg = load_config(run_dir)
            cfg = apply(cfg, {k: v for k, v in overrides.items() if v is not None} | set_values)
        except ConfigError as exc:
            raise SystemExit(f"error: {exc}") from exc
    else:
        song = args.song or file_values.get("song")
        method = args.method or file_values.get("method")
        if not args.out or not song or not method:
            raise SystemExit(
                "error: --song, --method (or a --config with song and method) and --out are required "
                "(or --resume runs/NAME)"
            )
        run_dir = Path(args.out)
        if (run_dir / "checkpoints").is_dir() and any((run_dir / "checkpoints").iterdir()):
            raise SystemExit(
                f"error: {run_dir} already holds checkpoints: pass --resume {run_dir} or a new --out"
            )
        preset = args.preset or file_values.pop("preset", None) or "paper"
        file_values.pop("preset", None)
        explicit = {
            "song": song,
            "method": method,
            "reference": args.reference,
            "songs_dir": args.songs_dir,
            "seed": args.seed,
            **overrides,
        }
        try:
            cfg = make_config(preset, **(file_values | {k: v for k, v in explicit.items() if v is not None}))
            cfg = apply(cfg, set_values)
        except ConfigError as exc:
            raise SystemExit(f"error: {exc}") from exc
    os.makedirs(run_dir, exist_ok=True)
    from apr_sim.world.songs import SongError

    envs = eval_env = None
    try:
        if cfg.env_backend != "shm":  # the default backend is built inside train()
            envs, eval_env = backend_envs(cfg, cfg.env_config())
        scalars = train(
            cfg,
            run_dir,
            resume=bool(args.resume),
            progress=not args.no_progress,
            envs=envs,
            eval_env=eval_env,
        )
    except (ConfigError, CheckpointError, ReferenceDatasetError, SongError) as exc:
        raise SystemExit(f"error: {exc}") from exc
    finally:
        if envs is not None:
            envs.close()
    f1 = scalars.get("charts/f1_eval", scalars.get("charts/f1_train", float("nan")))
    print(f"done: {run_dir} (last F1 {f1:.3f})")
    return 0
