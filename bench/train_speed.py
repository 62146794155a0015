"""Training speed against its floors, time shares, and the paper preset's wall-clock.

    python bench/train_speed.py [--song c_major_scale] [--num-envs 4] [--num-steps 64] [--iterations 2]

0. Floors, measured in this run with the paper's networks (1024-256) on this song's observation:
   * rollout: the trainer's rollout env steps/s against a bare ``VecPianoEnv`` loop with a zero
     policy at the same envs and workers (goal >= 80 %), with 1 and 2 workers, for the synchronous
     loop (``rollout_groups=1``) and the pipelined one (2, the default; ``apr_learning.rl.collect``);
   * PPO update: its time against a bare torch forward + backward (+ Adam step) of the same
     actor and critic on the same minibatches (goal <= 1.3x), with the FLOP count and GFLOP/s.
1. Real training iterations (method apr, paper-size nets 1024-256 and discriminator, paper PPO /
   APR settings, pipelined rollout) with ``num_workers`` = 1 and 2: rollout env steps/s, training
   steps/s (rollout + APR + PPO) and the share of each phase, from the last iteration (the first warms up).
2. The paper preset's per-iteration cost on this machine: rollout at the measured 2-worker rate for
   24 x 512 steps; the APR update and the rollout's style rewards timed at paper size; the PPO update
   timed on a paper-size minibatch (3072 x obs_dim) and scaled to 5 epochs x 12288 samples.
Prints numbers and ratios measured in this run only (CPU timings swing between runs).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import torch
from apr_learning.rl.apr import apr_update, rollout_style_rewards
from apr_learning.rl.config import TrainConfig, make_config
from apr_learning.rl.discriminator import TRANSITION_DIM, Discriminator
from apr_learning.rl.policy import ActorCritic
from apr_learning.rl.ppo import PPOBatch, ppo_update
from apr_learning.rl.replay import ReplayBuffer
from apr_learning.rl.train import make_envs, train


def reference_file(path: str, song: str) -> str:
    """A reference set from a perturbed IK-prior episode (the bench needs only its shape)."""
    import numpy as np
    from apr_hand.features import FEATURE_VERSION, transitions
    from apr_learning.dataset.build import Dataset, save_dataset
    from apr_sim.env.piano_env import PianoEnv

    env = PianoEnv(song)
    _, info = env.reset(seed=0)
    phis = [info["apr_features"]]
    rng = np.random.default_rng(0)
    for _ in range(100):
        phis.append(env.step(rng.normal(0, 1, 47).astype(np.float32))[4]["apr_features"])
    phi = np.asarray(phis)
    tr = np.concatenate([transitions(phi[:, h]) for h in range(2)]).astype(np.float32)
    hand = np.repeat([0, 1], len(phi) - 1)
    save_dataset(Dataset(tr, hand, hand.copy(), {"feature_version": FEATURE_VERSION}), path)
    return path


def timed_training(cfg: TrainConfig, run_dir: str) -> dict[str, float]:
    """Scalars of the last of cfg.ppo.num_iterations real iterations."""
    envs, eval_env = make_envs(cfg)
    try:
        return train(cfg, run_dir, progress=False, envs=envs, eval_env=eval_env)
    finally:
        envs.close()


def paper_update_costs(obs_dim: int, paper: TrainConfig) -> dict[str, float]:
    """Seconds per paper iteration of the APR update, style rewards, and the PPO update."""
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    disc = Discriminator(TRANSITION_DIM, paper.method_settings.disc_hidden_sizes)
    opt = torch.optim.Adam(disc.parameters(), lr=paper.method_settings.disc_learning_rate)
    replay = ReplayBuffer(paper.method_settings.replay_size, TRANSITION_DIM)
    replay.add(torch.rand(paper.batch_size * 2, TRANSITION_DIM))
    expert = torch.rand(746, TRANSITION_DIM)  # the paper's 373 transitions x 2 hands
    kw = dict(
        batch_size=paper.method_settings.disc_batch_size, w_gp=paper.method_settings.w_gp, generator=gen
    )
    apr_update(disc, opt, expert, replay, updates=1, **kw)  # warm-up
    t = time.perf_counter()
    apr_update(disc, opt, expert, replay, updates=paper.method_settings.disc_updates, **kw)
    t_apr = time.perf_counter() - t
    t = time.perf_counter()
    rollout_style_rewards(
        disc,
        torch.rand(paper.ppo.num_steps, paper.ppo.num_envs, 2, TRANSITION_DIM),
        paper.method_settings.style_lambda,
    )
    t_style = time.perf_counter() - t

    agent = ActorCritic(obs_dim, 47, paper.policy.hidden_sizes, paper.policy.init_log_std, True)
    popt = torch.optim.Adam(agent.parameters(), lr=paper.ppo.learning_rate, fused=True)
    mb = paper.batch_size // paper.ppo.num_minibatches
    n = 2 * mb
    with torch.no_grad():
        obs = torch.randn(n, obs_dim)
        act, logp, _, val = agent.act(obs)
    batch = PPOBatch(obs, act, logp, val, torch.randn(n), val + torch.randn(n))
    ppo_kw = dict(
        num_minibatches=2,
        clip_coef=0.2,
        vf_coef=0.5,
        ent_coef=0.0,
        max_grad_norm=0.5,
        norm_adv=True,
        clip_vloss=True,
        target_kl=None,
        generator=gen,
    )
    ppo_update(
        agent,
        popt,
        PPOBatch(*(x[:mb] for x in vars(batch).values())),
        epochs=1,
        **{**ppo_kw, "num_minibatches": 1},
    )
    t = time.perf_counter()
    ppo_update(agent, popt, batch, epochs=1, **ppo_kw)
    t_ppo_sample = (time.perf_counter() - t) / n
    return {"apr": t_apr, "style": t_style, "ppo": t_ppo_sample * paper.batch_size * paper.ppo.update_epochs}


def mlp_flops(sizes: list[int]) -> int:
    """Multiply-adds x 2 of one forward pass of an MLP with layer widths ``sizes`` (per sample)."""
    return 2 * sum(a * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))


def zero_policy_rate(cfg: TrainConfig, steps: int) -> float:
    """Env steps/s of VecPianoEnv alone (zero residual) at cfg's envs and workers."""
    import numpy as np

    envs, _ = make_envs(cfg)
    try:
        envs.reset(seed=0)
        zero = np.zeros((cfg.ppo.num_envs, 47), dtype=np.float32)
        envs.step(zero)
        t = time.perf_counter()
        for _ in range(steps):
            envs.step(zero)
        return cfg.ppo.num_envs * steps / (time.perf_counter() - t)
    finally:
        envs.close()


def ppo_floor(obs_dim: int, cfg: TrainConfig, samples: int) -> dict[str, float]:
    """Seconds of ``ppo_update`` (with the trainer's fused Adam, and with torch's default per-tensor
    Adam for the before/after) vs the bare forward + backward of the same nets on the same
    minibatches (the floor: no optimiser, no PPO arithmetic)."""
    torch.manual_seed(0)
    agent = ActorCritic(obs_dim, 47, cfg.policy.hidden_sizes, cfg.policy.init_log_std, True)
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        obs = torch.randn(samples, obs_dim)
        act, logp, _, val = agent.act(obs)
    batch = PPOBatch(obs, act, logp, val, torch.randn(samples), val + torch.randn(samples))
    kw = dict(num_minibatches=cfg.ppo.num_minibatches, clip_coef=0.2, vf_coef=0.5, ent_coef=0.0,
              max_grad_norm=0.5, norm_adv=True, clip_vloss=True, target_kl=None, generator=gen)  # fmt: skip
    out = {}
    for name, fused in (("ppo", True), ("ppo_unfused", False)):
        opt = torch.optim.Adam(agent.parameters(), lr=cfg.ppo.learning_rate, eps=1e-5, fused=fused)
        ppo_update(agent, opt, batch, epochs=1, **kw)  # warm-up
        t = time.perf_counter()
        ppo_update(agent, opt, batch, epochs=cfg.ppo.update_epochs, **kw)
        out[name] = time.perf_counter() - t
    mb = samples // cfg.ppo.num_minibatches
    t = time.perf_counter()
    for _ in range(cfg.ppo.update_epochs):
        for k in range(cfg.ppo.num_minibatches):
            x = obs[k * mb : (k + 1) * mb]
            loss = agent.actor(x).square().mean() + agent.critic(x).square().mean()
            agent.zero_grad(set_to_none=True)
            loss.backward()
    out["bare"] = time.perf_counter() - t
    sizes = [obs_dim, *cfg.policy.hidden_sizes]
    out["gflop"] = (
        cfg.ppo.update_epochs * samples * 3 * (mlp_flops([*sizes, 47]) + mlp_flops([*sizes, 1])) / 1e9
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--song", default="c_major_scale")
    ap.add_argument("--num-envs", type=int, default=4)
    ap.add_argument("--num-steps", type=int, default=64)
    ap.add_argument("--iterations", type=int, default=2)
    args = ap.parse_args()
    print(f"cpus={os.cpu_count()} torch_threads={torch.get_num_threads()} load={os.getloadavg()[0]:.1f}")
    paper = make_config("paper", method="apr", reference="unused")
    with tempfile.TemporaryDirectory() as tmp:
        ref = reference_file(os.path.join(tmp, "ref.npz"), args.song)
        results = {}
        # Rollout floor: the trainer's rollout against a zero policy on the same VecPianoEnv, for
        # the synchronous loop (rollout_groups=1) and the pipelined one (2, the default).
        for workers in (1, 2):
            bare = None
            for groups in (1, 2):
                cfg = make_config(
                    "paper", song=args.song, method="apr", reference=ref, num_envs=args.num_envs,
                    num_steps=args.num_steps, num_iterations=args.iterations, num_workers=workers,
                    rollout_groups=groups, eval_every=10**9, eval_max_steps=1, checkpoint_every=10**9,
                )  # fmt: skip
                bare = bare or zero_policy_rate(cfg, args.num_steps)
                s = timed_training(cfg, os.path.join(tmp, f"w{workers}g{groups}"))
                results[workers, groups] = s
                roll = s["charts/env_fps"]
                print(
                    f"rollout floor, {cfg.ppo.num_envs} envs, {workers} worker(s), rollout_groups={groups}: "
                    f"trainer {roll:.0f} env steps/s vs VecPianoEnv + zero policy {bare:.0f} "
                    f"-> {roll / bare:.0%} (goal >= 80 %)"
                )
        from apr_sim.env.piano_env import PianoEnv

        obs_dim = PianoEnv(args.song).observation_dim
        # PPO at the paper's minibatch size (24 x 512 / 4 = 3072 samples), two minibatches, one epoch
        fl_cfg = make_config("paper", method="apr", reference="unused", update_epochs=1, num_minibatches=2)
        fl = ppo_floor(obs_dim, fl_cfg, 2 * paper.batch_size // paper.ppo.num_minibatches)
        print(
            f"PPO floor: ppo_update {fl['ppo']:.2f} s (per-tensor Adam: {fl['ppo_unfused']:.2f} s) vs bare "
            f"forward+backward {fl['bare']:.2f} s -> x{fl['ppo'] / fl['bare']:.2f} "
            f"(per-tensor Adam x{fl['ppo_unfused'] / fl['bare']:.2f}; goal <= 1.3); {fl['gflop']:.0f} GFLOP "
            f"(1 epoch x 2 minibatches of {paper.batch_size // paper.ppo.num_minibatches}, "
            f"nets {paper.policy.hidden_sizes}, "
            f"obs {obs_dim}) -> {fl['gflop'] / fl['ppo']:.1f} GFLOP/s achieved, "
            f"{fl['gflop'] / fl['bare']:.1f} GFLOP/s bare (fwd+bwd counted as 3x the forward)"
        )
        for workers in (1, 2):
            s = results[workers, 2]
            total = s["charts/time_rollout"] + s["charts/time_disc"] + s["charts/time_ppo"]
            print(
                f"workers={workers} envs={args.num_envs} steps/rollout={args.num_steps}: "
                f"rollout {s['charts/env_fps']:.0f} env steps/s, training {s['charts/sps']:.0f} steps/s; "
                f"time share rollout {s['charts/time_rollout'] / total:.0%} / "
                f"discriminator {s['charts/time_disc'] / total:.0%} / PPO {s['charts/time_ppo'] / total:.0%}"
            )
        r1, r2 = results[1, 2]["charts/env_fps"], results[2, 2]["charts/env_fps"]
        t1, t2 = results[1, 2]["charts/sps"], results[2, 2]["charts/sps"]
        print(f"scaling 2 vs 1 workers: rollout x{r2 / r1:.2f}, training x{t2 / t1:.2f}")

        costs = paper_update_costs(obs_dim, paper)
        t_roll = paper.batch_size / max(r1, r2)  # the better worker count
        per_iter = t_roll + costs["apr"] + costs["style"] + costs["ppo"]
        print(
            f"paper iteration (24x512, nets 1024-256, obs_dim {obs_dim}) here: rollout {t_roll:.1f} s "
            f"+ APR update {costs['apr']:.1f} s + style rewards {costs['style']:.1f} s "
            f"+ PPO {costs['ppo']:.1f} s = {per_iter:.1f} s"
        )
        hours = per_iter * paper.ppo.num_iterations / 3600
        steps_m = paper.batch_size * paper.ppo.num_iterations / 1e6
        iters = paper.ppo.num_iterations
        print(f"paper preset ({iters} iterations, {steps_m:.1f} M steps): ~{hours:.0f} h here")


if __name__ == "__main__":
    main()
