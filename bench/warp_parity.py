"""Benchmark: one whole song under the IK prior in WarpPianoEnv and in PianoEnv, side by side.

Both envs get the very same residuals every step (PianoEnv's ``prior_residual``: zero residual,
the pedal on the goal); prints the share of (step, key) activations that agree, both F1s and both
mean task rewards. Warp's CPU device works (slowly: ~1-2 min a song here); ``--device cuda`` on a
GPU. The numbers of docs/training.md's parity table come from this.

Usage: ``python bench/warp_parity.py [--song stan] [--device cpu]``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from apr_learning.eval.task_metrics import per_step_prf
from apr_sim.batched.warp_env import WarpPianoEnv
from apr_sim.env.piano_env import PianoEnv

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SONGS = REPO.parent / "shared" / "data" / "pianomime"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--song", default="stan")
    parser.add_argument("--songs-dir", default=str(DEFAULT_SONGS) if DEFAULT_SONGS.is_dir() else None)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    warp = WarpPianoEnv(args.song, 2, songs_dir=args.songs_dir, device=args.device)
    cpu = PianoEnv(args.song, songs_dir=args.songs_dir)
    warp.reset(seed=0)
    cpu.reset(seed=0)
    act_w, act_c, goals, r_w, r_c = [], [], [], [], []
    while True:
        residual = cpu.prior_residual().astype(np.float32)
        _, reward_w, _, _, info_w = warp.step(np.stack([residual, residual]))
        _, reward_c, done, _, info_c = cpu.step(residual)
        act_w.append(info_w["key_activation"][0])
        act_c.append(info_c["key_activation"])
        goals.append(info_c["goal_keys"])
        r_w.append(reward_w[0])
        r_c.append(reward_c)
        if done:
            break
    act_w, act_c, goals = np.array(act_w), np.array(act_c), np.array(goals)
    f1_w, f1_c = per_step_prf(act_w, goals)[2].mean(), per_step_prf(act_c, goals)[2].mean()
    print(
        f"  {args.song}, {len(goals)} steps under the prior: key activations agree on "
        f"{100 * (act_w == act_c).mean():.2f} %; F1 WarpPianoEnv {f1_w:.3f} vs PianoEnv {f1_c:.3f}; "
        f"mean r^G {np.mean(r_w):.3f} vs {np.mean(r_c):.3f}"
    )


if __name__ == "__main__":
    main()
