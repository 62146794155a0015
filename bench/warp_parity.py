"""Benchmark: one whole song under the IK prior in WarpPianoEnv and in PianoEnv, side by side.

Both envs get the very same residuals every step (PianoEnv's ``prior_residual``: zero residual,
the pedal on the goal); prints the share of (step, key) activations that agree, both F1s and both
mean task rewards. Warp's CPU device works (slowly: ~1-2 min a song here); ``--device cuda`` on a
GPU. The numbers of docs/training.md's parity table come from this.

``--perturb K`` adds PianoEnv against itself: K more episodes with the same residuals plus
N(0, ``--sigma``²) noise (default 1e-5 of the residual's range, round-off-sized: with α = 0.03 a
few 1e-7 rad of actuator target), each compared with the unperturbed episode. Their spread is what
the contact-rich physics alone makes of a round-off-sized difference, the yardstick for the
Warp-vs-PianoEnv gap.

Usage: ``python bench/warp_parity.py [--song stan] [--device cpu] [--perturb 5]``
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from apr_learning.eval.task_metrics import per_step_prf
from apr_sim.batched.warp_env import WarpPianoEnv
from apr_sim.env.piano_env import PianoEnv

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SONGS = REPO.parent / "shared" / "data" / "pianomime"


@dataclass
class Episode:
    residuals: list[np.ndarray]
    activations: np.ndarray  # (T, 88) bool
    goals: np.ndarray  # (T, 88) bool
    rewards: np.ndarray  # (T,)

    @property
    def f1(self) -> float:
        return float(per_step_prf(self.activations, self.goals)[2].mean())


def cpu_episode(song: str, songs_dir: str | None, residuals: list[np.ndarray] | None = None) -> Episode:
    """PianoEnv's whole episode under ``residuals`` (None: its prior's own, recorded)."""
    env = PianoEnv(song, songs_dir=songs_dir)
    env.reset(seed=0)
    used, act, goals, rewards = [], [], [], []
    for t in range(env.num_steps):
        residual = env.prior_residual().astype(np.float32) if residuals is None else residuals[t]
        _, reward, done, _, info = env.step(residual)
        used.append(residual)
        act.append(info["key_activation"])
        goals.append(info["goal_keys"])
        rewards.append(reward)
        if done:
            break
    return Episode(used, np.array(act), np.array(goals), np.array(rewards))


def warp_episode(song: str, songs_dir: str | None, device: str, residuals: list[np.ndarray]) -> Episode:
    """WarpPianoEnv's episode (world 0 of 2, both given the same residuals) under ``residuals``."""
    env = WarpPianoEnv(song, 2, songs_dir=songs_dir, device=device)
    env.reset(seed=0)
    act, goals, rewards = [], [], []
    for residual in residuals:
        _, reward, _, _, info = env.step(np.stack([residual, residual]))
        act.append(info["key_activation"][0])
        goals.append(info["goal_keys"][0])
        rewards.append(reward[0])
    return Episode(residuals, np.array(act), np.array(goals), np.array(rewards))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--song", default="stan")
    parser.add_argument("--songs-dir", default=str(DEFAULT_SONGS) if DEFAULT_SONGS.is_dir() else None)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--perturb", type=int, default=0, help="PianoEnv-against-itself episodes")
    parser.add_argument("--sigma", type=float, default=1e-5, help="their residual noise")
    parser.add_argument("--no-warp", action="store_true", help="only the PianoEnv-against-itself row")
    args = parser.parse_args(argv)
    cpu = cpu_episode(args.song, args.songs_dir)
    if not args.no_warp:
        warp = warp_episode(args.song, args.songs_dir, args.device, cpu.residuals)
        print(
            f"  {args.song}, {len(cpu.goals)} steps under the prior: key activations agree on "
            f"{100 * (warp.activations == cpu.activations).mean():.2f} %; F1 WarpPianoEnv {warp.f1:.3f} "
            f"vs PianoEnv {cpu.f1:.3f}; mean r^G {warp.rewards.mean():.3f} vs {cpu.rewards.mean():.3f}"
        )
    if args.perturb:
        rng = np.random.default_rng(0)
        agree, f1s = [], []
        for _ in range(args.perturb):
            noisy = [r + rng.normal(0.0, args.sigma, r.shape).astype(np.float32) for r in cpu.residuals]
            other = cpu_episode(args.song, args.songs_dir, noisy)
            agree.append(100 * (other.activations == cpu.activations).mean())
            f1s.append(other.f1)
        spread = np.std(f1s, ddof=1) if len(f1s) > 1 else 0.0
        print(
            f"  {args.song}, PianoEnv against itself, {args.perturb} episodes with N(0, {args.sigma:g}²) "
            f"on the residuals: key activations agree on {np.mean(agree):.2f} % (min {np.min(agree):.2f}); "
            f"F1 {np.mean(f1s):.3f} ± {spread:.3f} (range {np.min(f1s):.3f}..{np.max(f1s):.3f}; "
            f"unperturbed {cpu.f1:.3f})"
        )


if __name__ == "__main__":
    main()
