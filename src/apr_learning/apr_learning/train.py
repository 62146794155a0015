"""Residual PPO with Adversarial Posture Regularization (and the PianoMime / task-only baselines).

Read top to bottom in the paper's order ("Alternating optimisation loop"):
  1. rollout collection in N parallel envs, storing each hand's Φ(s_t), Φ(s_t+1);
  2. APR update: transitions -> replay buffer, discriminator minibatch steps (Eq. lsgan + GP),
     style rewards for the rollout (Eq. style_reward, style_combined);
  3. hybrid reward (Eq. total_reward), GAE recomputed with it, PPO update (Eq. ppo).

  python -m apr_learning.train --song stan --method apr --reference ref.npz --out runs/NAME \
      [--preset smoke|demo|cpu|paper] [--songs-dir D] [--resume runs/NAME] [--seed S] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from .apr import apr_update, rollout_style_rewards, total_reward
from .baselines import fingertip_tracking_reward
from .checkpoint import (
    CheckpointError,
    find_resume_checkpoint,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from .config import PRESETS, ConfigError, TrainConfig, load_config, make_config, save_config
from .dataset import ReferenceDatasetError, load_reference
from .disc_diagnostics import discriminator_diagnostics, split_holdout
from .discriminator import FEATURE_DIM, TRANSITION_DIM, Discriminator, hand_transitions
from .export import export_policy
from .gae import compute_gae
from .policy import ActorCritic
from .ppo import PPOBatch, ppo_update
from .replay import ReplayBuffer
from .task_metrics import per_step_prf
from .tb import Logger


def load_expert_transitions(path: str | Path) -> torch.Tensor:
    """The pooled (both hands) reference transitions D as an (M, 82) float32 tensor."""
    transitions, _meta = load_reference(path)
    arr = np.asarray(transitions, dtype=np.float32).reshape(-1, TRANSITION_DIM)
    if arr.shape[0] == 0:
        raise ConfigError(f"reference dataset {path} holds no transitions")
    return torch.from_numpy(arr)


_WORKER_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def env_config(cfg: TrainConfig):
    """The apr_sim EnvConfig of a run: α = cfg.residual_scale, then cfg.env_overrides (nested
    sub-configs as dicts, e.g. ``{"physics": {"distal_coupling": True}}``)."""
    from apr_sim.config import env_config_from_dict

    try:
        return env_config_from_dict({"residual_scale": cfg.residual_scale, **cfg.env_overrides})
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"bad env_overrides {cfg.env_overrides}: {exc}") from exc


def make_envs(cfg: TrainConfig):
    """(vectorised training envs on cfg.workers processes, single evaluation env) for cfg.song."""
    from apr_sim.env import PianoEnv
    from apr_sim.vec_env import VecPianoEnv

    env_cfg = env_config(cfg)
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


def next_features(info: dict[str, Any], done: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Φ(s_t+1) of each env's step, Φ of the state the next step starts from), each (N, 2, 41).

    VecPianoEnv keeps the terminal step's values in ``info`` and reports an auto-reset env's new
    first state under ``reset_apr_features``: the last transition of an episode is (s_T-1, s_T),
    never (s_T-1, s_0 of the next episode).
    """
    phi_next = np.asarray(info["apr_features"], dtype=np.float32)
    phi_start = np.where(
        done[:, None, None], np.asarray(info["reset_apr_features"], dtype=np.float32), phi_next
    )
    return phi_next, phi_start


def step_f1(info: dict[str, Any]) -> np.ndarray:
    """Per-env per-step key F1 (RoboPianist convention) for the progress bar / TensorBoard."""
    return per_step_prf(np.asarray(info["key_activation"]), np.asarray(info["goal_keys"]))[2]


@torch.no_grad()
def evaluate(agent: ActorCritic, env, cfg: TrainConfig, device: torch.device, seed: int) -> dict[str, float]:
    """Deterministic episodes (mean residual): key F1, task return and cPSI/BSE/FAC of the episode."""
    from .naturalness import naturalness_from_hand_joints

    f1s, returns, nat = [], [], []
    for ep in range(cfg.eval_episodes):
        obs, info = env.reset(seed=seed + ep)
        acts, goals, joints, ret, done = [], [], [info["hand_joints"]], 0.0, False
        while not done:
            x = torch.as_tensor(obs, dtype=torch.float32, device=device)[None]
            residual = agent.mean_action(x).clamp(-cfg.clip_action, cfg.clip_action)[0].cpu().numpy()
            obs, r, term, trunc, info = env.step(residual)
            acts.append(info["key_activation"])
            goals.append(info["goal_keys"])
            joints.append(info["hand_joints"])
            ret += float(r)
            done = bool(term or trunc) or len(acts) == cfg.eval_max_steps
        f1s.append(float(per_step_prf(np.asarray(acts), np.asarray(goals))[2].mean()))
        returns.append(ret)
        nat.append(naturalness_from_hand_joints(np.asarray(joints)))
    out = {"f1": float(np.mean(f1s)), "return": float(np.mean(returns))}
    out |= {m: float(np.mean([n[m] for n in nat])) for m in ("cpsi", "bse", "fac")}
    return out


def seed_everything(seed: int) -> None:
    """Python, numpy, torch; deterministic CPU kernels."""
    random.seed(seed)
    np.random.seed(seed)  # noqa: NPY002 - third-party code may draw from it
    torch.manual_seed(seed)


def resolve_device(name: str) -> torch.device:
    """cpu / cuda / auto (CUDA when present); asking for missing CUDA is an error."""
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda requested but torch sees no CUDA device: use --device cpu")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    return torch.device(name)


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
    cfg.validate()
    save_config(cfg, run_dir)
    device = resolve_device(cfg.device)
    seed_everything(cfg.seed)

    # --- setup: reference set, envs, actor-critic, discriminator, buffers -------------------------------
    use_apr = cfg.method == "apr"
    expert = load_expert_transitions(cfg.reference) if use_apr else torch.zeros(0, TRANSITION_DIM)
    # A held-out slice of the reference set that D never trains on, for its diagnostics.
    expert, expert_holdout = split_holdout(
        expert, cfg.disc_holdout_fraction if use_apr else 0.0, torch.Generator().manual_seed(cfg.seed)
    )
    own_envs = envs is None
    if own_envs:
        envs, eval_env = make_envs(cfg)
    if envs.num_envs != cfg.num_envs:
        raise ConfigError(f"given envs hold {envs.num_envs} envs but the config asks for {cfg.num_envs}")
    from apr_sim.config import env_config_to_dict

    env_cfg_dict = env_config_to_dict(env_config(cfg))
    obs_dim, act_dim = int(envs.observation_dim), int(envs.action_dim)
    agent = ActorCritic(obs_dim, act_dim, cfg.hidden_sizes, cfg.init_log_std, cfg.normalize_obs).to(device)
    # fused: one kernel over all parameters instead of ~8 tensor ops each (Adam was ~25 % of a PPO
    # update on the paper's nets on a CPU); the same update rule.
    optimizer = torch.optim.Adam(agent.parameters(), lr=cfg.learning_rate, eps=1e-5, fused=True)
    disc = Discriminator(TRANSITION_DIM, cfg.disc_hidden_sizes).to(device)
    disc_opt = torch.optim.Adam(disc.parameters(), lr=cfg.disc_learning_rate, fused=True)
    replay = ReplayBuffer(cfg.replay_size, TRANSITION_DIM)
    if use_apr and cfg.disc_input_norm == "expert":
        disc.set_input_normalization(expert.mean(0).to(device), expert.std(0).to(device))
    sample_gen = torch.Generator().manual_seed(cfg.seed)  # minibatch / replay sampling
    start_iter, best_f1 = 0, -1.0

    if resume and (ckpt_path := find_resume_checkpoint(run_dir)) is not None:
        state = load_checkpoint(ckpt_path)  # on CPU: RNG states must stay CPU tensors
        agent.load_state_dict(state["agent"])
        optimizer.load_state_dict(state["optimizer"])
        disc.load_state_dict(state["disc"])
        disc_opt.load_state_dict(state["disc_optimizer"])
        replay.load_state_dict(state["replay"])
        sample_gen.set_state(state["sample_generator"])
        set_rng_state(state["rng"])
        start_iter, best_f1 = int(state["iteration"]), float(state["best_f1"])

    logger = Logger(run_dir / "tb", purge_step=start_iter * cfg.batch_size + 1 if start_iter else None)
    n, steps = cfg.num_envs, cfg.num_steps
    # Rollout storage, (T, N, ...) as in CleanRL.
    obs_buf = torch.zeros(steps, n, obs_dim)
    act_buf = torch.zeros(steps, n, act_dim)
    logp_buf, val_buf = torch.zeros(steps, n), torch.zeros(steps, n)
    r_task_buf, r_aux_buf, done_buf = torch.zeros(steps, n), torch.zeros(steps, n), torch.zeros(steps, n)
    phi_buf = torch.zeros(steps, n, 2, FEATURE_DIM)  # Φ(s_t), (T, N, 2, 41)
    phi_next_buf = torch.zeros_like(phi_buf)  # Φ(s_t+1)

    # Envs restart on resume (MuJoCo states are not checkpointed); the reset seed depends on the
    # iteration so a resumed run never replays its first episodes.
    obs_np, info = envs.reset(seed=cfg.seed + 10_007 * start_iter)
    if use_apr and info.get("apr_features") is None:
        raise ConfigError("the env reports no apr_features (is apr_retarget.features installed?)")
    phi_np = np.asarray(info["apr_features"], dtype=np.float32) if use_apr else None
    ep_return, ep_returns = np.zeros(n), []
    stop = {"flag": False}

    def _on_term(signum, _frame):  # SIGTERM/Ctrl-C: finish the iteration, checkpoint, exit
        stop["flag"] = True

    def training_state(done_iters: int, scalars: dict[str, float]) -> dict[str, Any]:
        """Everything --resume needs to continue the same schedule."""
        return {
            "iteration": done_iters, "best_f1": best_f1, "config": cfg.to_dict(), "obs_dim": obs_dim,
            "act_dim": act_dim, "env_config": env_cfg_dict, "agent": agent.state_dict(),
            "optimizer": optimizer.state_dict(), "disc": disc.state_dict(),
            "disc_optimizer": disc_opt.state_dict(), "replay": replay.state_dict(),
            "sample_generator": sample_gen.get_state(), "rng": rng_state(), "scalars": scalars,
        }  # fmt: skip

    saved_iter = start_iter
    old_handlers = {s: signal.signal(s, _on_term) for s in (signal.SIGTERM, signal.SIGINT)}
    bar = tqdm(
        total=cfg.num_iterations, initial=start_iter, disable=not progress, desc=f"{cfg.method}:{cfg.song}"
    )
    scalars: dict[str, float] = {}
    try:
        for iteration in range(start_iter, cfg.num_iterations):
            lr = cfg.learning_rate * cfg.lr_decay**iteration  # exponential decay per iteration (paper)
            for group in optimizer.param_groups:
                group["lr"] = lr
            t0 = time.perf_counter()
            term_sums: dict[str, float] = {}
            f1_sum = 0.0

            # ---- 1. rollout collection ---------------------------------------------------------------
            agent.eval()
            # The policy forward on N observations is tiny: one torch thread leaves the cores to the
            # env workers (idle OpenMP threads spin and steal their CPU); the updates use them all.
            torch_threads = torch.get_num_threads()
            torch.set_num_threads(1)
            for t in range(steps):
                if stop["flag"]:  # Ctrl-C also stops the env workers: do not wait for the rollout
                    break
                obs_t = torch.as_tensor(obs_np, dtype=torch.float32)
                with torch.inference_mode():
                    action, logp, _, value = agent.act(obs_t.to(device))
                residual = action.clamp(-cfg.clip_action, cfg.clip_action).cpu().numpy()
                try:
                    obs_np, r_task, term, trunc, info = envs.step(residual)
                except Exception:
                    if stop["flag"]:  # the workers died of the same Ctrl-C
                        break
                    raise
                done = np.logical_or(term, trunc)
                obs_buf[t], act_buf[t] = obs_t, action.cpu()
                logp_buf[t], val_buf[t] = logp.cpu(), value.cpu()
                r_task_buf[t] = torch.as_tensor(r_task, dtype=torch.float32)
                done_buf[t] = torch.as_tensor(done, dtype=torch.float32)
                if use_apr:
                    phi_next, phi_start = next_features(info, done)
                    phi_buf[t], phi_next_buf[t] = torch.from_numpy(phi_np), torch.from_numpy(phi_next)
                    phi_np = phi_start
                if cfg.method == "pianomime":
                    r_aux_buf[t] = torch.from_numpy(
                        fingertip_tracking_reward(
                            info["fingertips"],
                            info["demo_fingertips"],
                            cfg.track_bound,
                            cfg.track_margin,
                            cfg.track_use_z,
                        )
                    )
                for k, v in info["reward_terms"].items():
                    term_sums[k] = term_sums.get(k, 0.0) + float(np.mean(v))
                f1_sum += float(step_f1(info).mean())
                ep_return += r_task
                for i in np.flatnonzero(done):
                    ep_returns.append(float(ep_return[i]))
                    ep_return[i] = 0.0
            with torch.inference_mode():
                next_value = agent.value(torch.as_tensor(obs_np, dtype=torch.float32, device=device)).cpu()
            torch.set_num_threads(torch_threads)
            if stop["flag"]:  # interrupted mid-rollout: keep the last completed iteration
                if saved_iter < iteration:
                    save_checkpoint(run_dir, training_state(iteration, scalars), keep=cfg.keep_checkpoints)
                break
            t_rollout = time.perf_counter() - t0

            # ---- 2. APR update: replay <- policy transitions; D steps; style rewards ------------------
            t1 = time.perf_counter()
            disc_stats: dict[str, float] = {}
            if use_apr:
                transitions = hand_transitions(phi_buf, phi_next_buf)  # (T, N, 2, 82)
                replay.add(transitions.reshape(-1, TRANSITION_DIM))
                disc.train()
                disc_stats = apr_update(
                    disc,
                    disc_opt,
                    expert,
                    replay,
                    updates=cfg.disc_updates,
                    batch_size=cfg.disc_batch_size,
                    w_gp=cfg.w_gp,
                    generator=sample_gen,
                )
                r_aux_buf[:], logits = rollout_style_rewards(disc, transitions, cfg.style_lambda)
                disc_stats["d_rollout"] = float(logits.mean())
            t_disc = time.perf_counter() - t1

            # ---- 3. hybrid reward, GAE recomputed with it, PPO update --------------------------------
            t2 = time.perf_counter()
            w_aux = {"apr": cfg.w_style, "pianomime": cfg.w_track, "task": 0.0}[cfg.method]
            rewards = total_reward(r_task_buf, r_aux_buf, cfg.w_task, w_aux)
            advantages, returns = compute_gae(
                rewards, val_buf, done_buf, next_value, cfg.gamma, cfg.gae_lambda
            )
            batch = PPOBatch(
                obs_buf.reshape(-1, obs_dim).to(device),
                act_buf.reshape(-1, act_dim).to(device),
                logp_buf.reshape(-1).to(device),
                val_buf.reshape(-1).to(device),
                advantages.reshape(-1).to(device),
                returns.reshape(-1).to(device),
            )
            agent.train()
            ppo_stats = ppo_update(
                agent,
                optimizer,
                batch,
                epochs=cfg.update_epochs,
                num_minibatches=cfg.num_minibatches,
                clip_coef=cfg.clip_coef,
                vf_coef=cfg.vf_coef,
                ent_coef=cfg.ent_coef,
                max_grad_norm=cfg.max_grad_norm,
                norm_adv=cfg.norm_adv,
                clip_vloss=cfg.clip_vloss,
                target_kl=cfg.target_kl,
                generator=sample_gen,
            )
            # Normalise with statistics the PPO update did not see change mid-update: fold this
            # rollout's observations in afterwards (the next rollout uses them).
            if cfg.normalize_obs:
                agent.obs_norm.update(batch.obs)
            t_ppo = time.perf_counter() - t2

            # ---- logging, evaluation, checkpoints ----------------------------------------------------
            done_iters = iteration + 1
            global_step = done_iters * cfg.batch_size
            total = t_rollout + t_disc + t_ppo
            scalars = {
                "charts/f1_train": f1_sum / steps,
                "charts/reward_total": float(rewards.mean()),
                "charts/reward_task": float(r_task_buf.mean()),
                "charts/learning_rate": lr,
                "charts/env_fps": cfg.batch_size / max(t_rollout, 1e-9),
                "charts/sps": cfg.batch_size / max(total, 1e-9),
                "charts/time_rollout": t_rollout,
                "charts/time_disc": t_disc,
                "charts/time_ppo": t_ppo,
                **{f"charts/reward_{k}": v / steps for k, v in term_sums.items()},
                **{f"losses/{k}": v for k, v in ppo_stats.items()},
            }
            if cfg.method == "apr":
                scalars["charts/reward_style"] = float(r_aux_buf.mean())
                scalars |= {
                    "losses/disc_loss": disc_stats["loss"],
                    "losses/disc_lsgan": disc_stats["lsgan"],
                    "losses/grad_penalty": disc_stats["gp"],
                    "charts/d_expert": disc_stats["d_expert"],
                    "charts/d_policy": disc_stats["d_policy"],
                    "charts/d_rollout": disc_stats["d_rollout"],
                }
            elif cfg.method == "pianomime":
                scalars["charts/reward_tracking"] = float(r_aux_buf.mean())
            if ep_returns:
                scalars["charts/episodic_return"] = float(np.mean(ep_returns))
                ep_returns.clear()
            evaluated = done_iters % cfg.eval_every == 0 or done_iters == cfg.num_iterations
            is_best = False
            if evaluated:
                ev = evaluate(agent, eval_env, cfg, device, seed=cfg.seed + 999)
                scalars["charts/f1_eval"], scalars["charts/return_eval"] = ev["f1"], ev["return"]
                scalars |= {f"charts/{m}_eval": ev[m] for m in ("cpsi", "bse", "fac")}
                if use_apr and len(expert_holdout):
                    diag, tells = discriminator_diagnostics(
                        disc, expert_holdout, transitions.reshape(-1, TRANSITION_DIM)
                    )
                    scalars |= {f"apr_diag/{k}": v for k, v in diag.items()}
                    scalars |= {f"apr_diag/separation_top{i + 1}": v for i, (_, v) in enumerate(tells)}
                    logger.writer.add_text(
                        "apr_diag/tells", ", ".join(f"{n}: {v:.2f}" for n, v in tells), global_step
                    )
                is_best = ev["f1"] > best_f1
                best_f1 = max(best_f1, ev["f1"])
            logger.log(scalars, global_step)
            bar.set_postfix(
                f1=f"{scalars.get('charts/f1_eval', scalars['charts/f1_train']):.3f}",
                fps=f"{scalars['charts/env_fps']:.0f}",
            )
            bar.update(1)
            last = done_iters == cfg.num_iterations or stop["flag"]
            if done_iters % cfg.checkpoint_every == 0 or is_best or last:
                save_checkpoint(
                    run_dir, training_state(done_iters, scalars), best=is_best, keep=cfg.keep_checkpoints
                )
                saved_iter = done_iters
            if stop["flag"]:
                break
        if not stop["flag"]:
            export_policy(
                agent.cpu(),
                cfg,
                run_dir / "policy.pt",
                {"iteration": cfg.num_iterations, "best_f1": best_f1, "env_config": env_cfg_dict},
            )
    finally:
        bar.close()
        logger.close()
        if own_envs:
            envs.close()
        for s, h in old_handlers.items():
            signal.signal(s, h)
    return scalars


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The CLI of ``python -m apr_learning.train``: a few named flags, any TrainConfig field by
    ``--set key=value`` / ``--config run.yaml`` (precedence: preset < --config < flags < --set)."""
    from .train_cli import train_parser

    return train_parser(PRESETS).parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    from .train_cli import apply, backend_envs, load_config_file, parse_set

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
    from apr_sim.songs import SongError

    envs = eval_env = None
    try:
        if cfg.env_backend != "shm":  # the default backend is built inside train()
            envs, eval_env = backend_envs(cfg, env_config(cfg))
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


if __name__ == "__main__":
    raise SystemExit(main())
