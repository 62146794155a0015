"""VecPianoEnv: N PianoEnvs stepped in worker processes, results in shared-memory arrays.

Each worker owns a contiguous block of environments. The parent writes actions into shared memory
and sends one short command per worker over a pipe; workers step their envs, write observations,
rewards, flags and the per-step info arrays into shared memory and answer "ok" (or the formatted
traceback of an exception, re-raised in the parent as ``WorkerError``). Safe with the ``spawn`` and
``forkserver`` start methods: workers build their own environments from picklable arguments.

Auto-reset: an env whose episode ended is reset inside the same ``step`` call. The returned
observation is then the new episode's first one; the info arrays keep the terminal step's values,
and ``info["final_observation"]`` holds the terminal observation, with ``info["done"]`` flagging
those rows (``final_info`` = {"mask", "observation"} for the same thing, gymnasium-style).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from dataclasses import dataclass
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from apr_hand.spec import ACTION_DIM, FEATURE_DIM

from apr_sim.env.auto_reset import finish_step
from apr_sim.env.config import EnvConfig
from apr_sim.env.piano_env import PianoEnv
from apr_sim.env.step_info import STEP_INFO, batched_info, write_info
from apr_sim.world.songs import Song


class WorkerError(RuntimeError):
    """An exception inside a worker process; the message carries the worker's traceback."""


@dataclass(frozen=True)
class _Field:
    name: str
    shape: tuple[int, ...]
    dtype: str


def _fields(obs_dim: int) -> list[_Field]:
    """Every shared array: (name, per-env shape, dtype): the step's own arrays, then one per
    ``step_info.STEP_INFO`` field, then the auto-reset's first Φ."""
    return [
        _Field("actions", (ACTION_DIM,), "float32"),
        _Field("obs", (obs_dim,), "float32"),
        _Field("final_observation", (obs_dim,), "float32"),
        _Field("reward", (), "float64"),
        _Field("terminated", (), "bool"),
        _Field("truncated", (), "bool"),
        _Field("done", (), "bool"),
        *(_Field(f.name, f.shape, f.dtype) for f in STEP_INFO),
        _Field("reset_apr_features", (2, FEATURE_DIM), "float32"),
    ]


class _Buffers:
    """Named numpy views (leading num_envs) onto one shared-memory block."""

    def __init__(self, num_envs: int, obs_dim: int, name: str | None = None):
        fields = _fields(obs_dim)
        offsets, total = {}, 0
        for f in fields:
            nbytes = int(np.prod((num_envs, *f.shape))) * np.dtype(f.dtype).itemsize
            offsets[f.name] = (total, f)
            total += (nbytes + 63) // 64 * 64
        self.owner = name is None
        # Workers (spawn/forkserver) share the parent's resource tracker, which unlinks the block
        # once, when the parent's close() does.
        self.shm = SharedMemory(create=True, size=total) if name is None else SharedMemory(name=name)
        self.arrays: dict[str, np.ndarray] = {}
        for fname, (off, f) in offsets.items():
            self.arrays[fname] = np.ndarray(
                (num_envs, *f.shape), dtype=f.dtype, buffer=self.shm.buf, offset=off
            )

    def close(self) -> None:
        self.arrays.clear()
        self.shm.close()
        if self.owner:
            self.shm.unlink()


def reset_block(envs: list[PianoEnv], rngs: list, a: dict[str, np.ndarray], lo: int, seeds) -> None:
    """Reset a block of envs (rows lo.. of the arrays ``a``); env i gets ``seeds[i]`` (None: unseeded)
    and a fresh auto-reset generator from it."""
    for j, env in enumerate(envs):
        i = lo + j
        seed = None if seeds is None else seeds[i]
        rngs[j] = np.random.default_rng(seed)
        obs, info = env.reset(seed=None if seed is None else int(seed))
        a["obs"][i] = obs
        a["t"][i] = 0
        if info.get("apr_features") is not None:
            a["reset_apr_features"][i] = info["apr_features"]


def step_block(
    envs: list[PianoEnv], rngs: list, a: dict[str, np.ndarray], lo: int, rows: slice | None = None
) -> None:
    """Step a block of envs with ``a["actions"]`` rows lo..; auto-resets finished ones (module doc).

    ``rows`` (global indices) limits the step to the block's envs inside it (a pipelined rollout
    steps one group of envs while the policy evaluates the other)."""
    for j, env in enumerate(envs):
        i = lo + j
        if rows is not None and not rows.start <= i < rows.stop:
            continue
        obs, reward, term, trunc, info = env.step(a["actions"][i])
        a["reward"][i] = reward
        a["terminated"][i] = term
        a["truncated"][i] = trunc
        write_info(a, i, info)

        def reset(_done: bool, env: PianoEnv = env, rng: np.random.Generator = rngs[j]):
            obs, rinfo = env.reset(seed=int(rng.integers(2**31)))
            return obs, rinfo["apr_features"]

        out = finish_step(obs, info["apr_features"], bool(term), bool(trunc), reset)
        for key in ("done", "obs", "final_observation", "reset_apr_features"):
            a[key][i] = out[key]


def reset_result(a: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, Any]]:
    """(obs, info) of a reset, copied out of the arrays of every env."""
    return a["obs"].copy(), {"apr_features": a["reset_apr_features"].copy(), "t": a["t"].copy()}


def step_result(
    a: dict[str, np.ndarray], rows: slice = slice(None)
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
    """(obs, reward, terminated, truncated, info) of a step, copied out of the arrays of ``rows``."""
    done = a["done"][rows].copy()
    info = {
        **batched_info(a, rows),
        "done": done,
        "final_observation": a["final_observation"][rows].copy(),
        "reset_apr_features": a["reset_apr_features"][rows].copy(),
    }
    info["final_info"] = {"mask": done, "observation": info["final_observation"]}
    obs, reward = a["obs"][rows].copy(), a["reward"][rows].copy()
    return obs, reward, a["terminated"][rows].copy(), a["truncated"][rows].copy(), info


def check_rows(rows: slice, num_envs: int) -> slice:
    """``rows`` as a contiguous, non-empty ``slice(start, stop)`` of ``range(num_envs)``."""
    start, stop, step = rows.indices(num_envs)
    if step != 1 or start >= stop:
        raise ValueError(f"rows must be a non-empty contiguous slice of 0..{num_envs - 1}, got {rows}")
    return slice(start, stop)


def check_step_async(
    residuals: np.ndarray, rows: slice, num_envs: int, pending: list[slice]
) -> tuple[np.ndarray, slice]:
    """(residuals as float32, rows normalised) of a ``step_async`` call, or the error naming what
    is wrong: rows not a contiguous slice, residuals not (len(rows), 47), rows overlapping a
    pending call."""
    rows = check_rows(rows, num_envs)
    residuals = np.asarray(residuals, dtype=np.float32)
    if residuals.shape != (rows.stop - rows.start, ACTION_DIM):
        raise ValueError(
            f"residuals for rows {rows.start}:{rows.stop} must be "
            f"({rows.stop - rows.start}, {ACTION_DIM}), got {residuals.shape}"
        )
    for p in pending:
        if p.start < rows.stop and rows.start < p.stop:
            raise RuntimeError(f"rows {rows.start}:{rows.stop} overlap a pending step_async call")
    return residuals, rows


def check_step_wait(rows: slice, num_envs: int, pending: list[slice]) -> slice:
    """``rows`` normalised, if it is the oldest of the ``pending`` step_async calls' rows."""
    rows = check_rows(rows, num_envs)
    if not pending or pending[0] != rows:
        oldest = f"{pending[0].start}:{pending[0].stop}" if pending else "none"
        raise RuntimeError(
            f"step_wait({rows.start}:{rows.stop}) but the oldest pending step_async is "
            f"{oldest}: wait in the order the calls were started"
        )
    return rows


def _worker(conn, shm_name: str, num_envs: int, obs_dim: int, lo: int, hi: int, env_args: tuple) -> None:
    """Worker loop: owns envs lo..hi-1 (global indices into the shared arrays)."""
    bufs = None
    try:
        song, songs_dir, config = env_args
        envs = [PianoEnv(song, songs_dir=songs_dir, config=config) for _ in range(lo, hi)]
        bufs = _Buffers(num_envs, obs_dim, name=shm_name)
        a = bufs.arrays
        rngs = [np.random.default_rng() for _ in envs]
        conn.send(("ok", None))
    except Exception:  # noqa: BLE001 - reported to the parent verbatim
        conn.send(("error", traceback.format_exc()))
        return
    while True:
        try:
            cmd, payload = conn.recv()
        except (EOFError, KeyboardInterrupt):
            break
        try:
            if cmd == "close":
                break
            if cmd == "reset":
                reset_block(envs, rngs, a, lo, payload)
            elif cmd == "step":
                step_block(envs, rngs, a, lo, None if payload is None else slice(*payload))
            else:
                raise ValueError(f"unknown worker command {cmd!r}")
            conn.send(("ok", None))
        except Exception:  # noqa: BLE001 - reported to the parent verbatim
            conn.send(("error", traceback.format_exc()))
    bufs.close()
    conn.close()


class VecPianoEnv:
    """``num_envs`` PianoEnvs on ``num_workers`` processes with batched arrays (``step_info.STEP_INFO``).
    An ``apr_sim.env.vec_protocol.AsyncVecEnv``."""

    supports_async: ClassVar[bool] = True
    on_device: ClassVar[bool] = False

    def __init__(
        self,
        song: Song | str | Path,
        num_envs: int,
        num_workers: int | None = None,
        songs_dir: str | Path | None = None,
        config: EnvConfig | None = None,
        start_method: str = "forkserver",
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        config = config if config is not None else EnvConfig()
        probe = PianoEnv(song, songs_dir=songs_dir, config=config)  # validates song/config here
        self.song = probe.song
        self.num_envs = num_envs
        self.num_workers = max(1, min(num_workers or os.cpu_count() or 1, num_envs))
        self.observation_dim = probe.observation_dim
        self.action_dim = ACTION_DIM
        self.num_steps = probe.num_steps
        del probe
        self._bufs = _Buffers(num_envs, self.observation_dim)
        self._a = self._bufs.arrays
        ctx = mp.get_context(start_method)
        bounds = np.linspace(0, num_envs, self.num_workers + 1).round().astype(int)
        self._blocks = [range(int(bounds[w]), int(bounds[w + 1])) for w in range(self.num_workers)]
        self._pending: list[tuple[slice, list[int]]] = []  # step_async calls not yet waited for
        self._conns, self._procs = [], []
        self._closed = False
        env_args = (self.song, songs_dir, config)
        for w in range(self.num_workers):
            parent, child = ctx.Pipe()
            proc = ctx.Process(
                target=_worker,
                args=(
                    child,
                    self._bufs.shm.name,
                    num_envs,
                    self.observation_dim,
                    bounds[w],
                    bounds[w + 1],
                    env_args,
                ),
                daemon=True,
                name=f"piano-env-worker-{w}",
            )
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)
        try:
            self._gather()
        except Exception:
            self.close()
            raise

    def _gather(self, workers: list[int] | None = None) -> None:
        errors = []
        for w in range(self.num_workers) if workers is None else workers:
            conn = self._conns[w]
            try:
                status, payload = conn.recv()
            except EOFError:
                status, payload = "error", f"worker {w} exited (exit code {self._procs[w].exitcode})"
            if status != "ok":
                errors.append(f"--- worker {w} ---\n{payload}")
        if errors:
            raise WorkerError("environment worker failed:\n" + "\n".join(errors))

    def _broadcast(self, cmd: str, payload: Any = None) -> None:
        if self._closed:
            raise RuntimeError("VecPianoEnv is closed")
        if self._pending:
            raise RuntimeError(f"{cmd} while step_async calls are pending: step_wait them first")
        for conn in self._conns:
            conn.send((cmd, payload))
        self._gather()

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env (env i gets seed + i); returns (obs (N, obs_dim), info)."""
        seeds = None if seed is None else [seed + i for i in range(self.num_envs)]
        self._broadcast("reset", seeds)
        return reset_result(self._a)

    def step(self, residuals: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step all envs with residuals (N, 47); auto-resets finished ones (see module docstring)."""
        residuals = np.asarray(residuals, dtype=np.float32)
        if residuals.shape != (self.num_envs, ACTION_DIM):
            raise ValueError(f"residuals must be ({self.num_envs}, {ACTION_DIM}), got {residuals.shape}")
        self._a["actions"][:] = residuals
        self._broadcast("step")
        return step_result(self._a)

    def step_async(self, residuals: np.ndarray, rows: slice) -> None:
        """Start stepping the envs ``rows`` (a contiguous slice) with residuals (len(rows), 47) and
        return at once; :meth:`step_wait` with the same ``rows`` collects the result. Calls on
        disjoint row groups may be pending together (the policy acts on one group while the
        workers step the other); they are waited for in the order they were started."""
        if self._closed:
            raise RuntimeError("VecPianoEnv is closed")
        residuals, rows = check_step_async(residuals, rows, self.num_envs, [r for r, _ in self._pending])
        self._a["actions"][rows] = residuals
        workers = [w for w, b in enumerate(self._blocks) if b.start < rows.stop and rows.start < b.stop]
        for w in workers:
            self._conns[w].send(("step", (rows.start, rows.stop)))
        self._pending.append((rows, workers))

    def step_wait(self, rows: slice) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Wait for the oldest pending :meth:`step_async` (which must be for ``rows``) and return
        (obs, reward, terminated, truncated, info) of those rows, as ``step`` does for all."""
        rows = check_step_wait(rows, self.num_envs, [r for r, _ in self._pending])
        _, workers = self._pending.pop(0)
        self._gather(workers)
        return step_result(self._a, rows)

    def close(self) -> None:
        """Stop the workers and free the shared memory (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=2)
        for conn in self._conns:
            conn.close()
        self._bufs.close()

    def __enter__(self) -> VecPianoEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
