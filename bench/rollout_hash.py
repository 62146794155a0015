"""Fixed-seed rollouts of PianoEnv, hashed: run it before and after a speed change to show that the
numbers did not move (qpos, observations, rewards, Φ and the step info, each a SHA-256 prefix).

The same commit gives the same hashes on one machine; another CPU may give others (MuJoCo's and
numpy's kernels choose their vector paths by instruction set), so compare runs of one machine.
Run: python bench/rollout_hash.py [--steps 400] [--songs-dir ../shared/data/pianomime]
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import numpy as np
from apr_sim.env.config import EnvConfig
from apr_sim.env.piano_env import PianoEnv

DEFAULT_SONGS = Path(__file__).resolve().parents[2] / "shared" / "data" / "pianomime"
INFO_ARRAYS = ("key_activation", "goal_keys", "fingertips", "hand_joints", "ik_action", "action")


def rollout_hashes(env: PianoEnv, steps: int, noise: float = 0.2, seed: int = 0) -> dict[str, str]:
    """Hashes of ``steps`` steps of the prior plus seeded N(0, noise²) residuals (reset at the end)."""
    rng = np.random.default_rng(seed)
    hashes = {k: hashlib.sha256() for k in ("qpos", "obs", "reward", "phi", "info")}
    obs, info = env.reset(seed=seed)
    hashes["obs"].update(obs.tobytes())
    hashes["phi"].update(info["apr_features"].tobytes())
    for _ in range(steps):
        residual = (env.prior_residual() + rng.normal(0, noise, env.action_dim)).astype(np.float32)
        obs, reward, terminated, _, info = env.step(residual)
        hashes["qpos"].update(env.data.qpos.tobytes())
        hashes["obs"].update(obs.tobytes())
        hashes["reward"].update(np.float64(reward).tobytes())
        hashes["phi"].update(info["apr_features"].tobytes())
        for key in INFO_ARRAYS:
            hashes["info"].update(np.asarray(info[key]).tobytes())
        hashes["info"].update(repr(sorted((k, float(v)) for k, v in info["reward_terms"].items())).encode())
        if terminated:
            obs, info = env.reset(seed=seed)
    return {k: h.hexdigest()[:16] for k, h in hashes.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--songs-dir", default=str(DEFAULT_SONGS) if DEFAULT_SONGS.is_dir() else None)
    args = parser.parse_args()
    songs = ["twinkle"] + (["stan"] if args.songs_dir else [])
    for song in songs:
        for ik_loop in ("closed", "cached"):
            env = PianoEnv(song, songs_dir=args.songs_dir, config=EnvConfig(ik_loop=ik_loop))
            print(song, ik_loop, " ".join(f"{k}={v}" for k, v in rollout_hashes(env, args.steps).items()))


if __name__ == "__main__":
    main()
