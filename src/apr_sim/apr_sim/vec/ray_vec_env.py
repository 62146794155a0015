"""RayVecPianoEnv: VecPianoEnv's API with its env workers as Ray actors (one run's envs across nodes).

Each actor owns a contiguous block of environments, exactly as a ``VecPianoEnv`` worker process
does, and steps it with the same code (``vec_env.reset_block`` / ``step_block``): for a seed the
observations, rewards and infos equal the shared-memory backend's. Needs the optional ``ray``
package (``pip install ray``, or ``make install``).

Ray places, starts and kills the actors; how a step's actions and arrays travel is the transport:

* ``socket`` (the default): each actor listens on its node's address and the driver keeps one
  authenticated TCP connection to it (``multiprocessing.connection``, HMAC challenge on a random
  key handed to the actor through Ray). A step is one message each way, read by blocking calls:
  no task submission, no object store, no busy-waiting, and the actors may still sit on any node.
  ``auto`` uses it and falls back to ``ray`` (with a warning) where the connection cannot be made.
* ``ray``: one actor method call per step; the packed reply is split into chunks small enough for
  Ray to return inline in the task reply instead of through the object store.

Ray Compiled Graphs (``ray.dag`` shared-memory channels) were tried as the transport and dropped:
their readers spin (≈ 1 CPU core each while idle, Ray 2.60), which on a machine whose cores the
envs already use made steps slower, not faster.
"""

from __future__ import annotations

import os
import secrets
import socket
import warnings
from multiprocessing.connection import AuthenticationError, Connection, answer_challenge, deliver_challenge
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from apr_hand.spec import ACTION_DIM

from apr_sim.env.config import EnvConfig
from apr_sim.env.piano_env import PianoEnv
from apr_sim.vec.ray_actor import DONE_FIELDS, EnvBlock, chunks, connection, hot_layout
from apr_sim.vec.vec_env import (
    WorkerError,
    _fields,
    check_step_async,
    check_step_wait,
    reset_result,
    step_result,
)
from apr_sim.world.songs import Song

TRANSPORTS = ("auto", "socket", "ray")


def _import_ray():
    try:
        import ray  # noqa: PLC0415 - optional dependency
    except ImportError as exc:
        raise ImportError(
            "the ray env backend needs the ray package: pip install 'ray==2.60.0' (make install does)"
        ) from exc
    return ray


class RayVecPianoEnv:
    """``num_envs`` PianoEnvs on ``num_workers`` Ray actors; same API as ``VecPianoEnv``.

    Joins the Ray cluster at ``address`` (``auto``, ``HOST:PORT``; None: ``RAY_ADDRESS`` if set,
    else a local Ray started here and shut down by ``close()``). Each actor asks for
    ``cpus_per_worker`` CPUs; Ray places them on any node with room. ``transport`` (module
    docstring): ``auto`` (default), ``socket`` or ``ray``; ``self.transport`` says which is used.
    ``connect_timeout``: seconds for an actor's socket to be reached.
    An ``apr_sim.env.vec_protocol.AsyncVecEnv``.
    """

    supports_async: ClassVar[bool] = True
    on_device: ClassVar[bool] = False

    def __init__(
        self,
        song: Song | str | Path,
        num_envs: int,
        num_workers: int | None = None,
        songs_dir: str | Path | None = None,
        config: EnvConfig | None = None,
        address: str | None = None,
        cpus_per_worker: float = 1.0,
        transport: str = "auto",
        connect_timeout: float = 30.0,
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if transport not in TRANSPORTS:
            raise ValueError(f"transport {transport!r} unknown: use one of {', '.join(TRANSPORTS)}")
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
        self._conns: list[Connection] = []  # the socket transport's connections, one per actor
        self._pending: list[tuple[slice, list[int], list]] = []  # step_async calls not yet waited for
        self._owns_ray = not ray.is_initialized()
        if self._owns_ray:
            address = address or os.environ.get("RAY_ADDRESS")
            # A Ray of our own is this machine alone: its node (and so the actors' sockets) on loopback.
            local = {} if address else {"_node_ip_address": "127.0.0.1"}
            ray.init(address=address, include_dashboard=False, log_to_driver=False, **local)
        fields = _fields(self.observation_dim)
        self._a = {f.name: np.zeros((num_envs, *f.shape), dtype=f.dtype) for f in fields}
        bounds = np.linspace(0, num_envs, self.num_workers + 1).round().astype(int)
        self._slices = [slice(int(bounds[w]), int(bounds[w + 1])) for w in range(self.num_workers)]
        # Each actor's reply lands in its own byte buffer; views of the hot fields onto it.
        self._hot, self._views = [], []
        for s in self._slices:
            layout, size = hot_layout(s.stop - s.start, self.observation_dim)
            hot = np.zeros(size, dtype=np.uint8)
            self._hot.append(hot)
            self._views.append([(name, np.ndarray(shape, dt, hot, off)) for name, off, shape, dt in layout])
        actor = ray.remote(EnvBlock).options(num_cpus=cpus_per_worker)
        env_args = (self.song, songs_dir, config)
        self._actors = [actor.remote(s.start, s.stop, self.observation_dim, env_args) for s in self._slices]
        # The ray transport's step calls: one return value per reply chunk, no task events (their
        # bookkeeping costs each call time in the driver, the actor and the GCS).
        self._step_calls = [
            a.step.options(num_returns=len(chunks(hot.size)) + 1, enable_task_events=False)
            for a, hot in zip(self._actors, self._hot, strict=True)
        ]
        try:
            self.transport = self._connect(transport, connect_timeout)  # surfaces construction errors
            self._reset_blocks(None)
        except Exception:
            self.close()
            raise

    def _connect(self, transport: str, timeout: float) -> str:
        """Open the socket transport's connections (``socket``/``auto``); the transport used."""
        if transport == "ray":
            self._call("ping", [()] * self.num_workers)
            return "ray"
        key = secrets.token_bytes(32)
        addresses = self._call("listen", [(key, timeout)] * self.num_workers)
        try:
            for host, port in addresses:
                conn = connection(socket.create_connection((host, port), timeout=timeout))
                self._conns.append(conn)
                answer_challenge(conn, key)
                deliver_challenge(conn, key)
        except (OSError, EOFError, AuthenticationError) as exc:
            for conn in self._conns:
                conn.close()
            self._conns = []
            msg = f"cannot connect to environment actor at {host}:{port} ({exc!r})"
            if transport == "socket":
                raise WorkerError(msg) from exc
            warnings.warn(f"{msg}: using the ray transport (actor calls)", RuntimeWarning, stacklevel=3)
            return "ray"
        return "socket"

    def _call(self, method: str, args: list[tuple]) -> list:
        """``method(*args[w])`` on every actor w (an actor call each); their results."""
        refs = [getattr(a, method).remote(*x) for a, x in zip(self._actors, args, strict=True)]
        return self._get(refs)

    def _get(self, refs: list) -> list:
        try:
            return self._ray.get(refs)
        except self._ray.exceptions.RayError as exc:
            raise WorkerError(f"environment actor failed:\n{exc}") from exc

    def _check_idle(self, what: str) -> None:
        if self._closed:
            raise RuntimeError("RayVecPianoEnv is closed")
        if self._pending:
            raise RuntimeError(f"{what} while step_async calls are pending: step_wait them first")

    def _send(self, workers: list[int], msgs: list[tuple]) -> None:
        """Socket transport: one command to each of ``workers``."""
        for w, msg in zip(workers, msgs, strict=True):
            try:
                self._conns[w].send(msg)
            except OSError as exc:
                raise WorkerError(f"environment actor {w} failed:\n{self._lost(w, exc)}") from exc

    def _receive(self, workers: list[int]) -> list:
        """Socket transport: the reply of each of ``workers`` to its oldest command (a step's hot
        buffer into ``self._hot[w]``); every one is read before the failures, if any, are raised
        as one WorkerError naming the actors and their tracebacks."""
        out, errors = [], []
        for w in workers:
            conn = self._conns[w]
            try:
                kind, payload = conn.recv()
                if kind == "step":
                    conn.recv_bytes_into(self._hot[w])
            except (EOFError, OSError) as exc:
                kind, payload = "error", self._lost(w, exc)
            if kind == "error":
                s = self._slices[w]
                errors.append(f"--- actor {w} (envs {s.start}..{s.stop - 1}) ---\n{payload}")
            out.append(payload)
        if errors:
            raise WorkerError("environment actor failed:\n" + "\n".join(errors))
        return out

    def _lost(self, w: int, exc: BaseException) -> str:
        """Why actor w's connection broke: Ray's word on the actor if it died, else ``exc``."""
        try:
            self._ray.get(self._actors[w].ping.remote(), timeout=10)
        except self._ray.exceptions.RayError as err:
            return f"the actor died: {err}"
        except Exception as err:  # noqa: BLE001 - only a message is wanted
            return f"lost the connection to the actor ({exc!r}; ping: {err!r})"
        return f"lost the connection to the actor ({exc!r})"

    def _reset_blocks(self, seeds: list[int] | None) -> None:
        workers = list(range(self.num_workers))
        if self._conns:
            self._send(workers, [("reset", seeds)] * self.num_workers)
            blocks = self._receive(workers)
        else:
            blocks = self._call("reset", [(seeds,)] * self.num_workers)
        self._gather(blocks)

    def _start_steps(self, workers: list[int], actions: list[np.ndarray], local: list) -> list:
        """Send a step to each of ``workers``; what :meth:`_finish_steps` needs to collect them."""
        if self._conns:
            self._send(workers, [("step", (a, r)) for a, r in zip(actions, local, strict=True)])
            return []
        return [self._step_calls[w].remote(a, r) for w, a, r in zip(workers, actions, local, strict=True)]

    def _finish_steps(self, workers: list[int], refs: list) -> list[dict | None]:
        """The done rows' fields of each of ``workers``' step; their hot buffers in ``self._hot``."""
        if self._conns:
            return self._receive(workers)
        replies = self._get([r for rs in refs for r in rs])  # one ray.get for every chunk
        extras, i = [], 0
        for w in workers:
            hot = self._hot[w]
            for c in chunks(hot.size):
                hot[c] = replies[i]
                i += 1
            extras.append(replies[i])
            i += 1
        return extras

    def _gather(self, blocks: list[dict[str, np.ndarray]]) -> None:
        for s, block in zip(self._slices, blocks, strict=True):
            for k, v in block.items():
                self._a[k][s] = v

    def _unpack(self, extras: list[dict | None], workers: list[int], rows: slice) -> None:
        """Copy the replies of ``workers`` (hot buffers, done rows' ``extras``) into the arrays,
        their rows inside ``rows`` only."""
        for w, extra in zip(workers, extras, strict=True):
            s = self._slices[w]
            lo, hi = max(s.start, rows.start), min(s.stop, rows.stop)
            local = slice(lo - s.start, hi - s.start)
            for name, view in self._views[w]:
                self._a[name][lo:hi] = view[local]
            # env.auto_reset's contract without shipping it: rows not reset end where they stand
            self._a["final_observation"][lo:hi] = self._a["obs"][lo:hi]
            self._a["reset_apr_features"][lo:hi] = self._a["apr_features"][lo:hi]
            if extra is not None:
                done = s.start + extra["rows"]
                for k in DONE_FIELDS:
                    self._a[k][done] = extra[k]

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env (env i gets seed + i); returns (obs (N, obs_dim), info)."""
        self._check_idle("reset")
        self._reset_blocks(None if seed is None else [seed + i for i in range(self.num_envs)])
        return reset_result(self._a)

    def step(self, residuals: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step all envs with residuals (N, 47); auto-resets finished ones (as VecPianoEnv)."""
        residuals = np.asarray(residuals, dtype=np.float32)
        if residuals.shape != (self.num_envs, ACTION_DIM):
            raise ValueError(f"residuals must be ({self.num_envs}, {ACTION_DIM}), got {residuals.shape}")
        self._check_idle("step")
        workers = list(range(self.num_workers))
        refs = self._start_steps(workers, [residuals[s] for s in self._slices], [None] * self.num_workers)
        self._unpack(self._finish_steps(workers, refs), workers, slice(0, self.num_envs))
        return step_result(self._a)

    def step_async(self, residuals: np.ndarray, rows: slice) -> None:
        """Start stepping the envs ``rows`` and return at once (as ``VecPianoEnv.step_async``;
        each actor runs its calls in the order they were sent)."""
        if self._closed:
            raise RuntimeError("RayVecPianoEnv is closed")
        residuals, rows = check_step_async(residuals, rows, self.num_envs, [p[0] for p in self._pending])
        workers, actions, local = [], [], []
        for w, s in enumerate(self._slices):
            lo, hi = max(s.start, rows.start), min(s.stop, rows.stop)
            if lo < hi:
                workers.append(w)
                actions.append(residuals[lo - rows.start : hi - rows.start])
                local.append((lo - s.start, hi - s.start))
        self._pending.append((rows, workers, self._start_steps(workers, actions, local)))

    def step_wait(self, rows: slice) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Wait for the oldest pending :meth:`step_async` (which must be for ``rows``)."""
        rows = check_step_wait(rows, self.num_envs, [p[0] for p in self._pending])
        _, workers, refs = self._pending.pop(0)
        self._unpack(self._finish_steps(workers, refs), workers, rows)
        return step_result(self._a, rows)

    def close(self) -> None:
        """Kill the actors (and the local Ray this object started); idempotent."""
        if self._closed:
            return
        self._closed = True
        for conn in getattr(self, "_conns", []):
            try:
                conn.send(("close", None))
            except OSError:
                pass
            conn.close()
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
