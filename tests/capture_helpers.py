"""Shared helpers for the capture tests: synthetic wire hands, bridge start-up, subscriber process."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from apr_capture.hand_joints import NUM_JOINTS

REPO = Path(__file__).resolve().parents[1]


def xr_hand(side: str, phase: float = 0.0, n: int = NUM_JOINTS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A plausible hand in OpenXR axes (y up, -z forward): joints spread ~1.5 cm apart, unit quats."""
    sign = -1.0 if side == "left" else 1.0
    base = np.array([0.15 * sign, 0.9, -0.35])
    k = np.arange(n, dtype=np.float64)
    pos = base + np.stack([0.004 * np.sin(k + phase), 0.003 * np.cos(k), -0.006 * k], axis=1)
    ang = 0.1 * k + phase
    quat = np.stack([np.sin(ang / 2), np.zeros(n), np.zeros(n), np.cos(ang / 2)], axis=1)
    radii = 0.008 + 0.0001 * k
    return pos, quat, radii


def free_port() -> int:
    """A TCP port that is free now (also checked free for UDP by the caller's bind)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_bridge(spawn, *params: str, port: int | None = None, udp_port: int | None = None):
    """Start quest_bridge in its own process; returns (proc, port, udp_port, token) once it listens."""
    port = port or free_port()
    udp_port = udp_port or free_port()
    token = "testtoken123"
    cmd = [sys.executable, "-m", "apr_capture.quest_bridge", "--ros-args"]
    for p in (f"port:={port}", f"udp_port:={udp_port}", f"token:={token}", *params):
        cmd += ["-p", p]
    proc = spawn(cmd)
    wait_for_line(proc, "listening", timeout=20)
    return proc, port, udp_port, token


def wait_for_line(proc: subprocess.Popen, needle: str, timeout: float = 20.0) -> list[str]:
    """Read a process's stdout until a line contains ``needle``; fail with its output otherwise."""
    lines: list[str] = []
    deadline = time.monotonic() + timeout
    os.set_blocking(proc.stdout.fileno(), False)
    buf = ""
    while time.monotonic() < deadline:
        chunk = proc.stdout.read()
        if chunk:
            buf += chunk
            *done, buf = buf.split("\n")
            lines += done
            if any(needle in ln for ln in done):
                os.set_blocking(proc.stdout.fileno(), True)
                return lines
        elif proc.poll() is not None:
            break
        else:
            time.sleep(0.02)
    raise AssertionError(f"{needle!r} not seen (rc={proc.poll()}):\n" + "\n".join(lines) + buf)


def subscriber_cmd(out: Path, count: int, timeout: float = 30.0, topics: tuple[str, ...] = ()) -> list[str]:
    """Command line of a separate subscriber process dumping every HandSkeleton it gets as JSON."""
    cmd = [sys.executable, str(Path(__file__)), "subscribe", str(out), str(count), str(timeout)]
    return cmd + list(topics)


def _subscribe_main(out: str, count: str, timeout: str, *topics: str) -> None:
    import rclpy
    from apr_capture.skeleton_msg import msg_to_dict
    from rclpy.qos import qos_profile_sensor_data

    from apr_msgs.msg import HandSkeleton

    topics = topics or ("/apr/hands/left/skeleton", "/apr/hands/right/skeleton")
    rclpy.init()
    node = rclpy.create_node("test_skeleton_subscriber")
    got: list[dict] = []
    for topic in topics:
        qos = qos_profile_sensor_data
        node.create_subscription(
            HandSkeleton, topic, lambda m, t=topic: got.append({"topic": t, **msg_to_dict(m)}), qos
        )
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(node.count_publishers(t) == 0 for t in topics):
        rclpy.spin_once(node, timeout_sec=0.05)
    print("READY", flush=True)
    deadline = time.monotonic() + float(timeout)
    while len(got) < int(count) and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    Path(out).write_text("\n".join(json.dumps(g) for g in got))
    print(f"DONE {len(got)}", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    if sys.argv[1] == "subscribe":
        _subscribe_main(*sys.argv[2:])
