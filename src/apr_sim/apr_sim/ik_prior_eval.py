"""CLI: the IK prior's open-loop F1 on a song (zero residual; sustain pedal follows the goal).

``python -m apr_sim.ik_prior_eval --song stan [--songs-dir DIR]`` prints the per-step F1
(RoboPianist's definition) and the note-level F1 over the episode.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from tqdm import tqdm

from apr_sim.config import EnvConfig
from apr_sim.env import PianoEnv
from apr_sim.hand_spec import ACTION_DIM, SUSTAIN_ACTION_INDEX


def step_f1(active: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Per-step F1 over the 88 keys with zero_division = 1 (RoboPianist): (T,) from (T, 88) bools."""
    tp = (active & goal).sum(-1)
    fp = (active & ~goal).sum(-1)
    fn = (~active & goal).sum(-1)
    precision = np.where(tp + fp > 0, tp / np.maximum(tp + fp, 1), 1.0)
    recall = np.where(tp + fn > 0, tp / np.maximum(tp + fn, 1), 1.0)
    denom = precision + recall
    return np.where(denom > 0, 2 * precision * recall / np.where(denom > 0, denom, 1), 0.0)


def onset_f1(active: np.ndarray, goal: np.ndarray) -> float:
    """Note-level F1: key onsets (rising edges) in the goal vs. in the activations, matched per step ±1."""

    def onsets(x: np.ndarray) -> np.ndarray:
        prev = np.zeros_like(x)
        prev[1:] = x[:-1]
        return x & ~prev

    g, a = onsets(goal), onsets(active)
    near = a.copy()
    near[1:] |= a[:-1]
    near[:-1] |= a[1:]
    tp_g = (g & near).sum()
    near_g = g.copy()
    near_g[1:] |= g[:-1]
    near_g[:-1] |= g[1:]
    tp_a = (a & near_g).sum()
    recall = tp_g / max(g.sum(), 1)
    precision = tp_a / max(a.sum(), 1)
    return float(2 * precision * recall / max(precision + recall, 1e-12))


def rollout_prior(
    env: PianoEnv, seed: int = 0, progress: bool = True
) -> tuple[np.ndarray, np.ndarray, float]:
    """Play the IK prior alone; returns (activations (T, 88), goals (T, 88), env steps/s)."""
    env.reset(seed=seed)
    residual = np.zeros(ACTION_DIM, dtype=np.float32)
    acts, goals = [], []
    t0 = time.perf_counter()
    for t in tqdm(range(env.num_steps), desc=env.song.name, leave=False, disable=not progress):
        residual[SUSTAIN_ACTION_INDEX] = env.goal[t, -1]
        _, _, done, _, info = env.step(residual)
        acts.append(info["key_activation"])
        goals.append(info["goal_keys"])
        if done:
            break
    rate = len(acts) / (time.perf_counter() - t0)
    return np.array(acts), np.array(goals), rate


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--song", default="stan", help="song name or MIDI path")
    parser.add_argument("--songs-dir", default=None, help="folder of songs (PianoMime folders, MIDIs)")
    parser.add_argument("--lead", type=int, default=EnvConfig.ik_lead_steps, help="IK lead steps")
    args = parser.parse_args(argv)
    env = PianoEnv(args.song, songs_dir=args.songs_dir, config=EnvConfig(ik_lead_steps=args.lead))
    active, goal, rate = rollout_prior(env)
    f1 = step_f1(active, goal)
    print(
        f"song={env.song.name} steps={len(f1)} per-step F1 (RoboPianist)={f1.mean():.3f} "
        f"note-onset F1={onset_f1(active, goal):.3f} env steps/s={rate:.0f}"
    )


if __name__ == "__main__":
    main()
