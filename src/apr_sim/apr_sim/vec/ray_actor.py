"""The Ray actor side of ``RayVecPianoEnv``: one block of PianoEnvs (``EnvBlock``), stepped with
the shared-memory backend's own ``reset_block`` / ``step_block``, and the two transports' actor
ends: the packed reply buffer (``hot_layout``, ``chunks`` for Ray's inline replies) and the
authenticated socket it serves (``EnvBlock.listen``). The driver is ``apr_sim.vec.ray_vec_env``.
"""

from __future__ import annotations

import os
import socket
import threading
import traceback
from multiprocessing.connection import AuthenticationError, Connection, answer_challenge, deliver_challenge

import numpy as np

from apr_sim.env.piano_env import PianoEnv
from apr_sim.vec.vec_env import _fields, reset_block, step_block

# Sent back on every step, packed in one byte buffer (one object for Ray to move, not twenty);
# the terminal observation and the reset features only for the rows that auto-reset.
DONE_FIELDS = ("final_observation", "reset_apr_features")
HOT_FIELDS = tuple(f.name for f in _fields(1) if f.name not in ("actions", *DONE_FIELDS))


def hot_layout(n: int, obs_dim: int) -> tuple[list[tuple[str, int, tuple[int, ...], np.dtype]], int]:
    """([(field, byte offset, shape, dtype)] of the hot fields of n envs in one buffer, its size)."""
    out, off = [], 0
    for f in _fields(obs_dim):
        if f.name in HOT_FIELDS:
            dt = np.dtype(f.dtype)
            shape = (n, *f.shape)
            out.append((f.name, off, shape, dt))
            off += int(np.prod(shape)) * dt.itemsize
    return out, off


# Ray returns objects up to 100 KiB (its default max_direct_call_object_size) inline in the task's
# reply; bigger ones go through the object store, ≈ 2 ms more per call here. The ray transport
# returns the hot buffer (≈ 26 KB an env) in chunks below that size.
INLINE_BYTES = 90_000


def chunks(size: int) -> list[slice]:
    """Byte ranges of a ``size``-byte buffer, each at most ``INLINE_BYTES``."""
    return [slice(off, min(off + INLINE_BYTES, size)) for off in range(0, size, INLINE_BYTES)]


def connection(sock: socket.socket) -> Connection:
    """A blocking ``Connection`` on a TCP socket: no Nagle delay (a step is two small writes), and
    keepalive probes so that a peer whose node vanished is noticed within ≈ 25 s."""
    sock.setblocking(True)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
    for opt, value in (("TCP_KEEPIDLE", 10), ("TCP_KEEPINTVL", 5), ("TCP_KEEPCNT", 3)):
        if hasattr(socket, opt):
            sock.setsockopt(socket.IPPROTO_TCP, getattr(socket, opt), value)
    return Connection(sock.detach())


class EnvBlock:
    """The body of one Ray actor: envs lo..hi-1 and their arrays (rows 0..hi-lo-1)."""

    def __init__(self, lo: int, hi: int, obs_dim: int, env_args: tuple) -> None:
        song, songs_dir, config = env_args
        self.lo, self.n = lo, hi - lo
        self.envs = [PianoEnv(song, songs_dir=songs_dir, config=config) for _ in range(self.n)]
        self.rngs = [np.random.default_rng() for _ in self.envs]
        layout, size = hot_layout(self.n, obs_dim)
        self.hot = np.zeros(size, dtype=np.uint8)
        self.a = {name: np.ndarray(shape, dt, self.hot, off) for name, off, shape, dt in layout}
        for f in _fields(obs_dim):
            if f.name not in self.a:
                self.a[f.name] = np.zeros((self.n, *f.shape), dtype=f.dtype)

    def reset(self, seeds: list[int] | None) -> dict[str, np.ndarray]:
        block = None if seeds is None else seeds[self.lo : self.lo + self.n]
        reset_block(self.envs, self.rngs, self.a, 0, block)
        return {k: self.a[k] for k in ("obs", "t", "reset_apr_features")}

    def _step(self, actions: np.ndarray, rows: tuple[int, int] | None) -> dict[str, np.ndarray] | None:
        """Step into ``self.hot``; returns the done rows' terminal fields or None. ``rows``
        (block-local start, stop) steps only those envs, ``actions`` then holding just their rows."""
        sub = slice(0, self.n) if rows is None else slice(*rows)
        self.a["actions"][sub] = actions
        self.a["done"][:] = False  # rows not stepped now report no auto-reset
        step_block(self.envs, self.rngs, self.a, 0, sub)
        done = np.flatnonzero(self.a["done"])
        return {"rows": done, **{k: self.a[k][done] for k in DONE_FIELDS}} if done.size else None

    def step(self, actions: np.ndarray, rows: tuple[int, int] | None = None) -> tuple:
        """Ray transport: (the hot fields' buffer in ``chunks``..., the done rows' terminal
        fields or None), one return value each (the caller asks for that many)."""
        extra = self._step(actions, rows)
        return (*(self.hot[c] for c in chunks(self.hot.size)), extra)

    def ping(self) -> bool:
        return True

    def pid(self) -> int:
        """This actor's process id (tests wait for a killed actor's process to be gone)."""
        return os.getpid()

    def listen(self, authkey: bytes, timeout: float) -> tuple[str, int]:
        """Socket transport: listen on this node's address and return it (host, port); a thread
        serves the first connection that authenticates with ``authkey`` within ``timeout`` s.

        The address is the one the node registered with the cluster (``ray start
        --node-ip-address``; loopback for a Ray of one machine), not a guess from the network
        interfaces, so the listener is exactly as reachable as the node's own services."""
        import ray  # noqa: PLC0415 - inside a Ray actor

        node_id = ray.get_runtime_context().get_node_id()
        host = next(n["NodeManagerAddress"] for n in ray.nodes() if n["NodeID"] == node_id)
        server = socket.create_server((host, 0))
        server.settimeout(timeout)
        threading.Thread(target=self._serve, args=(server, authkey), name="env-block", daemon=True).start()
        return host, server.getsockname()[1]

    def _serve(self, server: socket.socket, authkey: bytes) -> None:
        with server:
            while True:  # a stranger failing the challenge does not take the driver's place
                try:
                    conn = connection(server.accept()[0])
                except OSError:  # timed out: the driver went on without this transport
                    return
                try:
                    deliver_challenge(conn, authkey)
                    answer_challenge(conn, authkey)
                    break
                except (AuthenticationError, EOFError, OSError):
                    conn.close()
        with conn:
            while True:
                try:
                    cmd, payload = conn.recv()
                except (EOFError, OSError):
                    return
                if cmd == "close":
                    return
                data = None
                try:
                    if cmd == "step":
                        reply, data = ("step", self._step(*payload)), self.hot
                    elif cmd == "reset":
                        reply = ("reset", self.reset(payload))
                    else:
                        raise ValueError(f"unknown command {cmd!r}")
                except Exception:  # noqa: BLE001 - reported to the driver verbatim
                    reply, data = ("error", traceback.format_exc()), None
                try:
                    conn.send(reply)
                    if data is not None:
                        conn.send_bytes(data)
                except OSError:
                    return
