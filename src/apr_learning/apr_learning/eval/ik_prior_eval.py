"""CLI: the IK prior's open-loop F1 on a song (zero residual; sustain pedal follows the goal).

``python -m apr_learning.eval.ik_prior_eval --song stan [--songs-dir DIR]`` prints the per-step F1
(RoboPianist's definition), the global-count key F1 and the note-onset F1 of the episode, computed
by ``apr_learning.eval.task_metrics`` (the project's one implementation of the metrics; imported here,
at the CLI, only).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from apr_sim.env.config import EnvConfig
from apr_sim.env.episode import play
from apr_sim.env.piano_env import PianoEnv


def rollout_prior(
    env: PianoEnv, seed: int = 0, progress: bool = True
) -> tuple[np.ndarray, np.ndarray, float]:
    """Play the IK prior alone; returns (activations (T, 88), goals (T, 88), env steps/s)."""
    t0 = time.perf_counter()
    episode = play(env, None, seed=seed, progress=env.song.name if progress else None)
    rate = episode.num_steps / (time.perf_counter() - t0)
    return episode.stacked("key_activation"), episode.stacked("goal_keys"), rate


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--song", default="stan", help="song name or MIDI path")
    parser.add_argument("--songs-dir", default=None, help="folder of songs (PianoMime folders, MIDIs)")
    parser.add_argument("--lead", type=int, default=EnvConfig.ik_lead_steps, help="IK lead steps")
    args = parser.parse_args(argv)
    env = PianoEnv(args.song, songs_dir=args.songs_dir, config=EnvConfig(ik_lead_steps=args.lead))
    active, goal, rate = rollout_prior(env)
    from apr_learning.eval.task_metrics import task_scores  # noqa: PLC0415 - top-layer CLI only

    scores = task_scores(active, goal, env.config.control_dt)
    print(
        f"song={env.song.name} steps={len(active)} per-step F1 (RoboPianist)={scores['f1']:.3f} "
        f"global-count key F1={scores['global_f1']:.3f} note-onset F1={scores['note_f1']:.3f} "
        f"env steps/s={rate:.0f}"
    )


if __name__ == "__main__":
    main()
