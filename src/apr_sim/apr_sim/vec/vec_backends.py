"""make_vec_env: the vectorised env of a backend, ``shm`` (worker processes) or ``ray`` (Ray actors)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from apr_sim.env.config import EnvConfig
from apr_sim.world.songs import Song

ENV_BACKENDS = ("shm", "ray")


def make_vec_env(
    backend: str,
    song: Song | str | Path,
    num_envs: int,
    num_workers: int | None = None,
    songs_dir: str | Path | None = None,
    config: EnvConfig | None = None,
    **kwargs: Any,
):
    """``VecPianoEnv`` (``shm``: processes on this machine, shared-memory arrays) or
    ``RayVecPianoEnv`` (``ray``: Ray actors, possibly on other nodes); same API and, for a seed,
    the same observations and rewards. ``kwargs`` go to the backend's constructor."""
    if backend == "shm":
        from apr_sim.vec.vec_env import VecPianoEnv

        return VecPianoEnv(song, num_envs, num_workers, songs_dir, config, **kwargs)
    if backend == "ray":
        from apr_sim.vec.ray_vec_env import RayVecPianoEnv

        return RayVecPianoEnv(song, num_envs, num_workers, songs_dir, config, **kwargs)
    raise ValueError(f"env backend {backend!r} unknown: use one of {', '.join(ENV_BACKENDS)}")
