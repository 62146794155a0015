"""make_vec_env: the vectorised env of a backend, ``shm`` (worker processes), ``ray`` (Ray actors) or
``warp`` (MuJoCo Warp worlds batched on one device)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # annotations only: importing ENV_BACKENDS (the trainer's config does) stays cheap
    from apr_sim.env.config import EnvConfig
    from apr_sim.world.songs import Song

ENV_BACKENDS = ("shm", "ray", "warp")
"""The env backends, the one list the trainer's config and CLIs check against."""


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
    the same observations and rewards. ``warp``: ``WarpPianoEnv``, the same API with every world on
    one device (float32 physics: close to, not equal to, the others; its docstring). ``kwargs`` go
    to the backend's constructor."""
    if backend == "shm":
        from apr_sim.vec.vec_env import VecPianoEnv

        return VecPianoEnv(song, num_envs, num_workers, songs_dir, config, **kwargs)
    if backend == "ray":
        from apr_sim.vec.ray_vec_env import RayVecPianoEnv

        return RayVecPianoEnv(song, num_envs, num_workers, songs_dir, config, **kwargs)
    if backend == "warp":  # one process, every world on kwargs["device"] (num_workers unused)
        from apr_sim.batched.warp_env import WarpPianoEnv

        return WarpPianoEnv(song, num_envs, songs_dir, config, **kwargs)
    raise ValueError(f"env backend {backend!r} unknown: use one of {', '.join(ENV_BACKENDS)}")
