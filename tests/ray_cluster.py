"""A real multi-node Ray cluster on this machine for tests: loopback addresses, own ports and temp dir.

Each node is one ``ray start --block`` process in its own session (process group); every Ray
process of that node (GCS, raylet, agents, workers and what the workers start) is in that group, so
``stop()`` ends exactly the processes this helper started, by process group, never ``ray stop``.
Nodes listen on distinct loopback addresses (127.0.0.2, 127.0.0.3, ...): Ray replaces 127.0.0.1
with the machine's outward address, but keeps the rest of 127.0.0.0/8. ``ray_test_env()`` gives
the cluster and its clients one token (Ray's token authentication) without writing ~/.ray.
"""

from __future__ import annotations

import os
import random
import secrets
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

RAY = Path(os.environ.get("VIRTUAL_ENV", "")) / "bin" / "ray"


# Multi-node on Linux (a test of a local Ray may have set it to 0 in this process's environment).
CLUSTER_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "1"}


def ray_test_env() -> None:
    """Token authentication with a token in the environment (inherited by every Ray process and
    client this test process starts), no usage stats."""
    os.environ.setdefault("RAY_AUTH_MODE", "token")
    os.environ.setdefault("RAY_AUTH_TOKEN", secrets.token_hex(32))
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"


def _free(host: str, port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    with socket.socket() as s:  # Ray binds some ports on every interface
        try:
            s.bind(("", port))
        except OSError:
            return False
    return True


def _port_block(host: str, count: int, rng: random.Random) -> int:
    """The first port of ``count`` consecutive free ports (bounded tries)."""
    for _ in range(200):
        base = rng.randrange(20_000, 60_000 - count)
        if all(_free(host, base + i) for i in range(count)):
            return base
    raise RuntimeError(f"no {count} consecutive free ports on {host}")


@dataclass
class RayNode:
    """One ``ray start --block`` process and its address."""

    ip: str
    proc: subprocess.Popen
    log: Path

    def raylet_pids(self) -> list[int]:
        """Pids of this node's raylet (children of the ``ray start`` process)."""
        out = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                text = stat.read_text()
            except OSError:
                continue
            comm = text[text.index("(") + 1 : text.rindex(")")]
            ppid = int(text[text.rindex(")") + 2 :].split()[1])
            if ppid == self.proc.pid and comm == "raylet":
                out.append(int(stat.parent.name))
        return out


@dataclass
class LocalRayCluster:
    """``head()`` then ``add_worker()``; ``address`` for ``ray.init``/``--ray``; ``stop()`` always."""

    num_cpus: int = 1
    temp_dir: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="rt", dir="/tmp")))
    nodes: list[RayNode] = field(default_factory=list)
    port: int = 0
    env: dict[str, str] = field(default_factory=lambda: dict(CLUSTER_ENV))

    @property
    def address(self) -> str:
        return f"{self.nodes[0].ip}:{self.port}"

    def _start(self, ip: str, extra: list[str], timeout: float) -> RayNode:
        rng = random.Random(os.getpid() * 1000 + len(self.nodes))
        base = _port_block(ip, 60, rng)
        ports = {
            "--node-manager-port": base,
            "--object-manager-port": base + 1,
            "--dashboard-agent-listen-port": base + 2,
            "--dashboard-agent-grpc-port": base + 3,
            "--runtime-env-agent-port": base + 4,
            "--metrics-export-port": base + 5,
            "--min-worker-port": base + 10,
            "--max-worker-port": base + 59,
        }
        log = self.temp_dir / f"node{len(self.nodes)}.log"
        cmd = [str(RAY), "start", "--block", "--node-ip-address", ip, "--num-cpus", str(self.num_cpus),
               "--object-store-memory", str(80 * 1024 * 1024), "--disable-usage-stats"]  # fmt: skip
        cmd += [str(x) for kv in ports.items() for x in kv] + extra
        ray_test_env()
        env = {**os.environ, **self.env}
        with open(log, "wb") as fh:
            proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        node = RayNode(ip, proc, log)
        self.nodes.append(node)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise RuntimeError(f"ray start exited {proc.returncode}:\n{log.read_text()[-3000:]}")
            if "Ray runtime started" in log.read_text(errors="replace") and node.raylet_pids():
                return node
            time.sleep(0.5)
        raise RuntimeError(f"ray start did not come up in {timeout:.0f} s:\n{log.read_text()[-3000:]}")

    def head(self, timeout: float = 120.0) -> RayNode:
        rng = random.Random(os.getpid())
        ip = "127.0.0.2"
        self.port = _port_block(ip, 3, rng)
        extra = ["--head", "--port", str(self.port), "--ray-client-server-port", str(self.port + 1),
                 "--dashboard-port", str(self.port + 2), "--include-dashboard", "false",
                 "--temp-dir", str(self.temp_dir)]  # fmt: skip
        return self._start(ip, extra, timeout)

    def add_worker(self, timeout: float = 120.0) -> RayNode:
        ip = f"127.0.0.{2 + len(self.nodes)}"
        return self._start(ip, ["--address", self.address], timeout)

    def kill_raylet(self, node: RayNode) -> int:
        """SIGKILL the node's raylet (a node failure); returns its pid."""
        (pid,) = node.raylet_pids()
        os.kill(pid, signal.SIGKILL)
        return pid

    def stop(self) -> None:
        """SIGTERM each node's process group, SIGKILL what is left after a grace period."""
        for node in reversed(self.nodes):
            _signal_group(node.proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + 8
        for node in reversed(self.nodes):
            try:
                node.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
            _signal_group(node.proc.pid, signal.SIGKILL)
            try:
                node.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        shutil.rmtree(self.temp_dir, ignore_errors=True)

    def __enter__(self) -> LocalRayCluster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _signal_group(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except ProcessLookupError:
        pass
