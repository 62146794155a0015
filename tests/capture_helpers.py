"""Shared helpers for the capture tests: synthetic wire hands, bridge start-up, subscriber process."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np
from apr_hand.openxr import NUM_JOINTS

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


def unique_prefix() -> str:
    """A topic prefix no other test uses: endpoints of earlier tests' processes (same ROS domain)
    can linger in discovery for a while and would otherwise count as matched subscribers."""
    return f"/t{uuid.uuid4().hex[:10]}/hands"


def hand_topics(prefix: str) -> tuple[str, str]:
    return f"{prefix}/left/skeleton", f"{prefix}/right/skeleton"


def start_bridge(spawn, *params: str, port: int | None = None, udp_port: int | None = None):
    """Start quest_bridge in its own process; returns (proc, port, udp_port, token) once it listens.

    The bridge publishes on a unique prefix; ``proc.topics`` holds its (left, right) topics. Its sim
    relay listens in that prefix's namespace (where a test starts its mirror).
    """
    port = port or free_port()
    udp_port = udp_port or free_port()
    token = "testtoken123"
    prefix = unique_prefix()
    sim_ns = f"sim_namespace:={prefix.rsplit('/', 1)[0]}"
    cmd = [sys.executable, "-m", "apr_capture.quest_bridge", "--topic-prefix", prefix, "--ros-args"]
    for p in (f"port:={port}", f"udp_port:={udp_port}", f"token:={token}", sim_ns, *params):
        cmd += ["-p", p]
    proc = spawn(cmd)
    proc.topics = hand_topics(prefix)
    wait_for_line(proc, "listening", timeout=20)
    return proc, port, udp_port, token


def output_lines(proc: subprocess.Popen) -> list[str]:
    """Lines the process printed so far (a reader thread collects them, so reads never block)."""
    if not hasattr(proc, "apr_lines"):
        proc.apr_lines = []

        def _reader() -> None:
            for line in proc.stdout:
                proc.apr_lines.append(line.rstrip("\n"))

        threading.Thread(target=_reader, daemon=True).start()
    return proc.apr_lines


def wait_for_line(proc: subprocess.Popen, needle: str, timeout: float = 20.0) -> list[str]:
    """Wait until a line of the process's output contains ``needle``; fail with its output otherwise."""
    lines = output_lines(proc)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(needle in ln for ln in lines):
            return lines
        if proc.poll() is not None:
            time.sleep(0.2)
            if any(needle in ln for ln in lines):
                return lines
            break
        time.sleep(0.02)
    raise AssertionError(f"{needle!r} not seen (rc={proc.poll()}):\n" + "\n".join(lines))


def subscriber_cmd(
    out: Path, count: int, timeout: float = 30.0, topics: tuple[str, ...] = (), idle: float = 0.0
) -> list[str]:
    """Command line of a separate subscriber process dumping every HandSkeleton it gets as JSON.

    It stops after ``count`` messages, ``timeout`` s, or (``idle`` > 0) ``idle`` s without a message.
    """
    cmd = [sys.executable, str(Path(__file__)), "subscribe", str(out), str(count), str(timeout), str(idle)]
    return cmd + list(topics)


def _subscribe_main(out: str, count: str, timeout: str, idle: str, *topics: str) -> None:
    import signal as _signal

    import rclpy
    from apr_capture.skeleton_msg import msg_to_dict
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    from apr_msgs.msg import HandSkeleton

    # Best effort like the bridge's sensor-data publishers, but a deep reader history: a test
    # subscriber starved of CPU must not lose frames to its own queue (depth 5 in sensor-data QoS).
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
    topics = topics or ("/apr/hands/left/skeleton", "/apr/hands/right/skeleton")
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = [False]
    _signal.signal(_signal.SIGINT, lambda *_: stop.__setitem__(0, True))
    node = rclpy.create_node("test_skeleton_subscriber")
    got: list[dict] = []

    def on_msg(m, topic: str) -> None:
        if not any(g["topic"] == topic for g in got):
            print(f"FIRST {topic}", flush=True)
        got.append({"topic": topic, "recv_ns": time.time_ns(), **msg_to_dict(m)})

    for topic in topics:
        node.create_subscription(HandSkeleton, topic, lambda m, t=topic: on_msg(m, t), qos)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(node.count_publishers(t) == 0 for t in topics) and not stop[0]:
        rclpy.spin_once(node, timeout_sec=0.05)
    print("READY", flush=True)
    deadline = time.monotonic() + float(timeout)
    last = time.monotonic()
    while len(got) < int(count) and time.monotonic() < deadline and not stop[0]:
        n = len(got)
        rclpy.spin_once(node, timeout_sec=0.05)
        if len(got) > n:
            last = time.monotonic()
        elif got and float(idle) > 0 and time.monotonic() - last > float(idle):
            break
    Path(out).write_text("\n".join(json.dumps(g) for g in got))
    print(f"DONE {len(got)}", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def seq_skeleton(seq: int):
    """The HandSkeleton the test publisher sends as message ``seq`` (values derived from seq)."""
    from apr_msgs.msg import HandSkeleton

    msg = HandSkeleton()
    msg.header.frame_id = f"seq_{seq}"
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000 + seq // 100, (seq % 100) * 10_000_000
    msg.handedness = seq % 2
    msg.tracked = True
    msg.confidence = 0.5
    for j, pose in enumerate(msg.poses):
        pose.position.x, pose.position.y, pose.position.z = seq * 1e-3, j * 1e-2, -0.5
    msg.radii = np.full(NUM_JOINTS, 0.01, dtype=np.float32)
    msg.valid = [True] * NUM_JOINTS
    return msg


def hand_seq_skeleton(side: int, seq: int):
    """seq_skeleton(seq) as hand ``side`` (0 left, 1 right): one handedness a topic, as the bridge sends."""
    msg = seq_skeleton(seq)
    msg.handedness = side
    return msg


def hands_publisher_cmd(prefix: str, rate_hz: float) -> list[str]:
    """A separate process publishing hand_seq_skeleton(0|1, 0, 1, ...) reliably on
    ``prefix``/left/skeleton and ``prefix``/right/skeleton at rate_hz until SIGINT ("SENT n")."""
    return [sys.executable, str(Path(__file__)), "publish", *hand_topics(prefix), str(rate_hz)]


def publisher_cmd(topic: str, rate_hz: float) -> list[str]:
    """A separate process publishing seq_skeleton(0, 1, ...) reliably at rate_hz until SIGINT."""
    return [sys.executable, str(Path(__file__)), "publish", topic, str(rate_hz)]


def _publish_main(*args: str) -> None:
    import signal as _signal

    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    from apr_msgs.msg import HandSkeleton

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = [False]
    _signal.signal(_signal.SIGINT, lambda *_: stop.__setitem__(0, True))
    *topics, rate_hz = args
    node = rclpy.create_node("test_seq_publisher")
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    pubs = [node.create_publisher(HandSkeleton, t, qos) for t in topics]
    while not stop[0] and min(p.get_subscription_count() for p in pubs) == 0:
        time.sleep(0.01)
    print("PUBLISHING", flush=True)
    seq, period, t_next = 0, 1.0 / float(rate_hz), time.monotonic()
    while not stop[0]:
        if len(pubs) == 1:
            pubs[0].publish(seq_skeleton(seq))
        else:
            for side, pub in enumerate(pubs):
                pub.publish(hand_seq_skeleton(side, seq))
        seq += 1
        t_next += period
        time.sleep(max(0.0, t_next - time.monotonic()))
    print(f"SENT {seq}", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    if sys.argv[1] == "subscribe":
        _subscribe_main(*sys.argv[2:])
    elif sys.argv[1] == "publish":
        _publish_main(*sys.argv[2:])


def ws_url(port: int, token: str | None, scheme: str = "ws") -> str:
    return f"{scheme}://127.0.0.1:{port}/ws" + (f"?token={token}" if token is not None else "")


def ws_request(ws, kind: str, **fields) -> dict:
    """Send a control message on an open sync WebSocket and return the reply of the same type."""
    ws.send(json.dumps({"type": kind, **fields}))
    while True:
        reply = json.loads(ws.recv(timeout=5))
        if reply.get("type") == kind:
            return reply


def wait_subscribed(ws, timeout: float = 15.0) -> dict:
    """Poll the bridge's status until both hand topics have a matched subscriber."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status = ws_request(ws, "status")
        if min(status["subscribers"].values()) >= 1:
            return status
        time.sleep(0.05)
    raise AssertionError(f"bridge never matched the subscriber: {status}")


def warm_up(send, procs_and_needles: list[tuple[subprocess.Popen, str]], timeout: float = 15.0) -> float:
    """Best-effort topics drop what is sent before both ends have matched. Call ``send()`` every
    20 ms until every (process, needle) pair was printed (e.g. the subscriber's "FIRST <topic>").
    Returns the wall time after warm-up: messages stamped later are the real test traffic."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if all(any(needle in ln for ln in output_lines(p)) for p, needle in procs_and_needles):
            return time.time()
        send()
        time.sleep(0.02)
    raise AssertionError(f"warm-up never reached {procs_and_needles}")


def read_dump(path: Path) -> list[dict]:
    text = path.read_text() if path.exists() else ""
    return [json.loads(line) for line in text.splitlines() if line.strip()]
