"""Capture bench helpers: quest_bridge / reference_recorder child processes, bridge status, RSS."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def unique_prefix() -> str:
    """An absolute topic prefix no other run on this ROS domain uses."""
    return f"/bench{uuid.uuid4().hex[:8]}/hands"


class Proc:
    """A child in its own process group whose output lines a thread collects. ``stop`` ends
    exactly this pid (SIGINT, then SIGKILL after ``timeout``)."""

    def __init__(self, cmd: list[str]) -> None:
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
        )
        self.pid = self.proc.pid
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def wait_for(self, needle: str, timeout: float = 30.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            hit = next((ln for ln in self.lines if needle in ln), None)
            if hit is not None:
                return hit
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise RuntimeError(f"{self.proc.args[2]}: {needle!r} not seen:\n" + "\n".join(self.lines[-20:]))

    def stop(self, timeout: float = 15.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


def rss_mib(pid: int) -> float:
    """Resident set size of ``pid`` (its Python process: the bootstrap re-exec keeps the pid)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def bridge_status(port: int, token: str) -> dict:
    from websockets.sync.client import connect

    with connect(f"ws://127.0.0.1:{port}/ws?token={token}", open_timeout=5) as ws:
        ws.send(json.dumps({"type": "status"}))
        while True:
            reply = json.loads(ws.recv(timeout=5))
            if reply.get("type") == "status":
                return reply


def start_bridge(prefix: str, *extra: str) -> tuple[Proc, int, int, str]:
    """A quest_bridge publishing on ``prefix``; returns (proc, ws port, udp port, token) once it listens."""
    port, udp, token = free_port(), free_port(), os.urandom(8).hex()
    cmd = [sys.executable, "-m", "apr_capture.quest_bridge", "--port", str(port), "--udp-port", str(udp)]
    cmd += ["--token", token, "--topic-prefix", prefix, *extra]
    bridge = Proc(cmd)
    bridge.wait_for("listening")
    return bridge, port, udp, token


def start_recorder(bag: Path, topics: list[str], *extra: str) -> Proc:
    cmd = [sys.executable, "-m", "apr_capture.reference_recorder", "--out", str(bag), "--topics", *topics]
    return Proc(cmd + list(extra))


def wait_matched(port: int, token: str, timeout: float = 20.0) -> None:
    """Until both bridge topics have a subscriber (the recorder's)."""
    deadline = time.monotonic() + timeout
    while min(bridge_status(port, token)["subscribers"].values()) < 1:
        if time.monotonic() > deadline:
            raise RuntimeError("the bridge never matched the recorder's subscriptions")
        time.sleep(0.05)
