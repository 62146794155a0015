"""RayVecPianoEnv: VecPianoEnv's API with its env workers as Ray actors (one run's envs across nodes).

Each actor owns a contiguous block of environments, exactly as a ``VecPianoEnv`` worker process
does, and steps it with the same code (``vec_env.reset_block`` / ``step_block``): for a seed the
observations, rewards and infos equal the shared-memory backend's. Actions go to the actors and the
block arrays come back through Ray's object store, so the actors may live on any node of the
cluster. Needs the optional ``ray`` package (``pip install ray``, or ``make install``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from apr_hand.spec import ACTION_DIM

from apr_sim.config import EnvConfig
from apr_sim.env import PianoEnv
from apr_sim.songs import Song
from apr_sim.vec_env import (
    WorkerError,
    _fields,
    check_step_async,
    check_step_wait,
    reset_block,
    reset_result,
    step_block,
    step_result,
)

# Sent back on every step, packed in one byte buffer (one object for Ray to move, not twenty);
# the terminal observation and the reset features only for the rows that auto-reset.
_DONE_FIELDS = ("final_observation", "reset_apr_features")
_HOT_FIELDS = tuple(f.name for f in _fields(1) if f.name not in ("actions", *_DONE_FIELDS))


def _layout(n: int, obs_dim: int) -> tuple[list[tuple[str, int, tuple[int, ...], np.dtype]], int]:
    """([(field, byte offset, shape, dtype)] of the hot fields of n envs in one buffer, its size)."""
    out, off = [], 0
    for f in _fields(obs_dim):
        if f.name in _HOT_FIELDS:
            dt = np.dtype(f.dtype)
            shape = (n, *f.shape)
            out.append((f.name, off, shape, dt))
            off += int(np.prod(shape)) * dt.itemsize
    return out, off


def _import_ray():
    try:
        import ray  # noqa: PLC0415 - optional dependency
    except ImportError as exc:
        raise ImportError(
            "the ray env backend needs the ray package: pip install 'ray==2.60.0' (make install does)"
        ) from exc
    return ray


class _EnvBlock:
    """The body of one Ray actor: envs lo..hi-1 and their arrays (rows 0..hi-lo-1)."""

    def __init__(self, lo: int, hi: int, obs_dim: int, env_args: tuple) -> None:
        song, songs_dir, config = env_args
        self.lo, self.n = lo, hi - lo
        self.envs = [PianoEnv(song, songs_dir=songs_dir, config=config) for _ in range(self.n)]
        self.rngs = [np.random.default_rng() for _ in self.envs]
        layout, size = _layout(self.n, obs_dim)
        self.hot = np.zeros(size, dtype=np.uint8)
        self.a = {name: np.ndarray(shape, dt, self.hot, off) for name, off, shape, dt in layout}
        for f in _fields(obs_dim):
            if f.name not in self.a:
                self.a[f.name] = np.zeros((self.n, *f.shape), dtype=f.dtype)

    def reset(self, seeds: list[int] | None) -> dict[str, np.ndarray]:
        block = None if seeds is None else seeds[self.lo : self.lo + self.n]
        reset_block(self.envs, self.rngs, self.a, 0, block)
        return {k: self.a[k] for k in ("obs", "t", "reset_apr_features")}

    def step(
        self, actions: np.ndarray, rows: tuple[int, int] | None = None
    ) -> tuple[np.ndarray, dict[str, np.ndarray] | None]:
        """(the hot fields' buffer, the done rows' terminal fields or None); ``rows`` (block-local
        start, stop) steps only those envs, ``actions`` then holding just their rows."""
        sub = slice(0, self.n) if rows is None else slice(*rows)
        self.a["actions"][sub] = actions
        self.a["done"][:] = False  # rows not stepped now report no auto-reset
        step_block(self.envs, self.rngs, self.a, 0, sub)
        done = np.flatnonzero(self.a["done"])
        extra = {"rows": done, **{k: self.a[k][done] for k in _DONE_FIELDS}} if done.size else None
        return self.hot, extra


class RayVecPianoEnv:
    """``num_envs`` PianoEnvs on ``num_workers`` Ray actors; same API as ``VecPianoEnv``.

    Joins the Ray cluster at ``address`` (``auto``, ``HOST:PORT``; None: ``RAY_ADDRESS`` if set,
    else a local Ray started here and shut down by ``close()``). Each actor asks for
    ``cpus_per_worker`` CPUs; Ray places them on any node with room.
    """

    def __init__(
        self,
        song: Song | str | Path,
        num_envs: int,
        num_workers: int | None = None,
        songs_dir: str | Path | None = None,
        config: EnvConfig | None = None,
        address: str | None = None,
        cpus_per_worker: float = 1.0,
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        ray = _import_ray()
        self._ray = ray
        config = config if config is not None else EnvConfig()
        probe = PianoEnv(song, songs_dir=songs_dir, config=config)  # validates song/config here
        self.song = probe.song
        self.num_envs = num_envs
        self.num_workers = max(1, min(num_workers or os.cpu_count() or 1, num_envs))
        self.observation_dim = probe.observation_dim
        self.action_dim = ACTION_DIM
        self.num_steps = probe.num_steps
        del probe
        self._closed = False
        self._pending: list[tuple[slice, list[int], list]] = []  # step_async calls not yet waited for
        self._owns_ray = not ray.is_initialized()
        if self._owns_ray:
            address = address or os.environ.get("RAY_ADDRESS")
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
        fields = _fields(self.observation_dim)
        self._a = {f.name: np.zeros((num_envs, *f.shape), dtype=f.dtype) for f in fields}
        bounds = np.linspace(0, num_envs, self.num_workers + 1).round().astype(int)
        self._slices = [slice(int(bounds[w]), int(bounds[w + 1])) for w in range(self.num_workers)]
        self._layouts = [_layout(s.stop - s.start, self.observation_dim)[0] for s in self._slices]
        actor = ray.remote(_EnvBlock).options(num_cpus=cpus_per_worker)
        env_args = (self.song, songs_dir, config)
        self._actors = [actor.remote(s.start, s.stop, self.observation_dim, env_args) for s in self._slices]
        try:
            self._call("reset", [None] * self.num_workers)  # surfaces construction errors now
        except Exception:
            self.close()
            raise

    def _call(self, method: str, payloads: list) -> list:
        if self._closed:
            raise RuntimeError("RayVecPianoEnv is closed")
        refs = [getattr(a, method).remote(p) for a, p in zip(self._actors, payloads, strict=True)]
        try:
            return self._ray.get(refs)
        except self._ray.exceptions.RayError as exc:
            raise WorkerError(f"environment actor failed:\n{exc}") from exc

    def _gather(self, blocks: list[dict[str, np.ndarray]]) -> None:
        for s, block in zip(self._slices, blocks, strict=True):
            for k, v in block.items():
                self._a[k][s] = v

    def _unpack(self, replies: list[tuple[np.ndarray, dict | None]], workers: list[int], rows: slice) -> None:
        """Copy the replies of ``workers`` into the arrays, their rows inside ``rows`` only."""
        for w, (hot, extra) in zip(workers, replies, strict=True):
            s = self._slices[w]
            lo, hi = max(s.start, rows.start), min(s.stop, rows.stop)
            local = slice(lo - s.start, hi - s.start)
            for name, off, shape, dt in self._layouts[w]:
                self._a[name][lo:hi] = np.ndarray(shape, dt, hot, off)[local]
            if extra is not None:
                done = s.start + extra["rows"]
                for k in _DONE_FIELDS:
                    self._a[k][done] = extra[k]

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env (env i gets seed + i); returns (obs (N, obs_dim), info)."""
        seeds = None if seed is None else [seed + i for i in range(self.num_envs)]
        self._gather(self._call("reset", [seeds] * self.num_workers))
        return reset_result(self._a)

    def step(self, residuals: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step all envs with residuals (N, 47); auto-resets finished ones (as VecPianoEnv)."""
        residuals = np.asarray(residuals, dtype=np.float32)
        if residuals.shape != (self.num_envs, ACTION_DIM):
            raise ValueError(f"residuals must be ({self.num_envs}, {ACTION_DIM}), got {residuals.shape}")
        self._unpack(
            self._call("step", [residuals[s] for s in self._slices]),
            list(range(self.num_workers)),
            slice(0, self.num_envs),
        )
        return step_result(self._a)

    def step_async(self, residuals: np.ndarray, rows: slice) -> None:
        """Start stepping the envs ``rows`` and return at once (as ``VecPianoEnv.step_async``;
        each actor runs its calls in the order they were sent)."""
        if self._closed:
            raise RuntimeError("RayVecPianoEnv is closed")
        residuals, rows = check_step_async(residuals, rows, self.num_envs, [p[0] for p in self._pending])
        workers, refs = [], []
        for w, s in enumerate(self._slices):
            lo, hi = max(s.start, rows.start), min(s.stop, rows.stop)
            if lo < hi:
                local = (lo - s.start, hi - s.start)
                payload = residuals[lo - rows.start : hi - rows.start]
                refs.append(self._actors[w].step.remote(payload, local))
                workers.append(w)
        self._pending.append((rows, workers, refs))

    def step_wait(self, rows: slice) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Wait for the oldest pending :meth:`step_async` (which must be for ``rows``)."""
        rows = check_step_wait(rows, self.num_envs, [p[0] for p in self._pending])
        _, workers, refs = self._pending.pop(0)
        try:
            replies = self._ray.get(refs)
        except self._ray.exceptions.RayError as exc:
            raise WorkerError(f"environment actor failed:\n{exc}") from exc
        self._unpack(replies, workers, rows)
        return step_result(self._a, rows)

    def close(self) -> None:
        """Kill the actors (and the local Ray this object started); idempotent."""
        if self._closed:
            return
        self._closed = True
        ray = self._ray
        if ray.is_initialized():
            for actor in getattr(self, "_actors", []):
                ray.kill(actor)
            if self._owns_ray:
                ray.shutdown()

    def __enter__(self) -> RayVecPianoEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
