"""Capture bench helpers: quest_bridge / reference_recorder child processes, bridge status, RSS."""

from __future__ import annotations

import json
import os
import socket
import sys
import time
import uuid
from pathlib import Path

from apr_capture.child_process import ChildProcess


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def unique_prefix() -> str:
    """An absolute topic prefix no other run on this ROS domain uses."""
    return f"/bench{uuid.uuid4().hex[:8]}/hands"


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


def start_bridge(prefix: str, *extra: str) -> tuple[ChildProcess, int, int, str]:
    """A quest_bridge publishing on ``prefix``; returns (proc, ws port, udp port, token) once it listens."""
    port, udp, token = free_port(), free_port(), os.urandom(8).hex()
    cmd = [sys.executable, "-m", "apr_capture.quest_bridge", "--port", str(port), "--udp-port", str(udp)]
    cmd += ["--token", token, "--topic-prefix", prefix, *extra]
    bridge = ChildProcess(cmd, new_session=True)
    bridge.wait_for("listening")
    return bridge, port, udp, token


def start_recorder(bag: Path, topics: list[str], *extra: str) -> ChildProcess:
    cmd = [sys.executable, "-m", "apr_capture.reference_recorder", "--out", str(bag), "--topics", *topics]
    return ChildProcess(cmd + list(extra), new_session=True)


def wait_matched(port: int, token: str, timeout: float = 20.0) -> None:
    """Until both bridge topics have a subscriber (the recorder's)."""
    deadline = time.monotonic() + timeout
    while min(bridge_status(port, token)["subscribers"].values()) < 1:
        if time.monotonic() > deadline:
            raise RuntimeError("the bridge never matched the recorder's subscriptions")
        time.sleep(0.05)
