"""Capture latency bench: bridge-receive -> subscriber latency at 90 Hz (both hands), highest
sustained frame rate, and a plain rclpy publisher -> subscriber baseline measured in the same run."""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import rclpy
from apr_capture.wire import encode_frame, hand_to_wire
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from apr_msgs.msg import HandSkeleton

TOPICS = ("/apr/hands/left/skeleton", "/apr/hands/right/skeleton")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _hand(side: str) -> dict:
    sign = -1.0 if side == "left" else 1.0
    k = np.arange(26)
    pos = np.stack([0.15 * sign + 0.002 * k, 0.9 + 0 * k, -0.35 - 0.006 * k], 1)
    return hand_to_wire(side, pos, None, np.full(26, 0.008))


def _udp_sender(port: int, token: str, rate: float, duration: float, counter) -> None:
    """Send both-hand frames at ``rate`` Hz for ``duration`` s (own process: no GIL sharing)."""
    text = encode_frame(1.0, [_hand("left"), _hand("right")])[:-1] + f',"token":"{token}"}}'
    head, tail = text.split('"t":1.0', 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    n, t0 = 0, time.monotonic()
    while (now := time.monotonic()) - t0 < duration:
        due = t0 + n / rate
        if due > now:
            time.sleep(due - now)
        sock.sendto(f'{head}"t":{time.time():.6f}{tail}'.encode(), ("127.0.0.1", port))
        n += 1
    counter.value = n


def _ros_publisher(rate: float, duration: float, counter) -> None:
    """Baseline: a plain rclpy publisher of HandSkeleton stamped at publish time."""
    rclpy.init()
    node = rclpy.create_node("bench_baseline_pub")
    pubs = [node.create_publisher(HandSkeleton, t, qos_profile_sensor_data) for t in TOPICS]
    while min(p.get_subscription_count() for p in pubs) == 0:
        time.sleep(0.01)
    time.sleep(0.3)
    msg = HandSkeleton()
    n, t0 = 0, time.monotonic()
    while (now := time.monotonic()) - t0 < duration:
        due = t0 + n / rate
        if due > now:
            time.sleep(due - now)
        for side, pub in enumerate(pubs):
            ns = time.time_ns()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
            msg.handedness = side
            pub.publish(msg)
        n += 1
    counter.value = n
    node.destroy_node()
    rclpy.try_shutdown()


class Receiver:
    """Subscriber on both hand topics; records (receive time - header stamp) per message."""

    def __init__(self) -> None:
        self.node = rclpy.create_node("bench_receiver")
        self.lat: list[float] = []
        self.lock = threading.Lock()
        for t in TOPICS:
            # Best effort like the bridge, but a deep queue so the bench's own reader is not the bottleneck.
            qos = QoSProfile(depth=500, reliability=ReliabilityPolicy.BEST_EFFORT)
            self.node.create_subscription(HandSkeleton, t, self._cb, qos)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # ExternalShutdownException at the end of the run
            pass

    def _cb(self, msg: HandSkeleton) -> None:
        now = time.time()
        with self.lock:
            self.lat.append(now - (msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9))

    def take(self) -> np.ndarray:
        with self.lock:
            out, self.lat = np.array(self.lat), []
        return out

    def wait_publishers(self) -> None:
        while min(self.node.count_publishers(t) for t in TOPICS) == 0:
            time.sleep(0.02)


def _run(target, *args) -> int:
    ctx = mp.get_context("spawn")  # never fork a process that holds a DDS participant
    counter = ctx.Value("i", 0)
    proc = ctx.Process(target=target, args=(*args, counter))
    proc.start()
    proc.join()
    return counter.value


def _stats(lat: np.ndarray) -> str:
    ms = lat * 1e3
    return f"p50 {np.percentile(ms, 50):.2f} ms  p95 {np.percentile(ms, 95):.2f} ms  (n={len(ms)})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=4.0, help="seconds per measurement [4]")
    ap.add_argument("--rates", type=float, nargs="*", default=[90, 150, 250, 400, 600, 900, 1350])
    args = ap.parse_args()
    rclpy.init()
    rx = Receiver()

    # Baseline: plain rclpy publish -> subscribe at 90 Hz, both hands.
    sent = _run(_ros_publisher, 90.0, args.duration)
    time.sleep(0.3)
    base = rx.take()
    print(f"baseline rclpy pub->sub @ 90 Hz x2 hands: {_stats(base)}  delivered {len(base)}/{2 * sent}")

    port, udp, token = _free_port(), _free_port(), "benchtoken"
    cmd = [sys.executable, "-m", "apr_capture.quest_bridge", "--port", str(port), "--udp-port", str(udp)]
    cmd += ["--token", token, "--time-source", "receive", "--max-rate", "100000", "--tracking-timeout-s", "5"]
    bridge = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for line in bridge.stdout:
            if "listening" in line:
                break
        rx.wait_publishers()
        time.sleep(0.5)
        # stamp = the bridge's receive time (time_source:=receive), so this is receive -> subscriber.
        sent = _run(_udp_sender, udp, token, 90.0, args.duration)
        time.sleep(0.3)
        lat = rx.take()
        print(f"bridge receive->subscriber @ 90 Hz x2 hands: {_stats(lat)}  delivered {len(lat)}/{2 * sent}")
        print(
            f"ratio bridge/baseline: p50 {np.median(lat) / np.median(base):.2f}x  "
            f"p95 {np.percentile(lat, 95) / np.percentile(base, 95):.2f}x"
        )
        best = 0.0
        for rate in args.rates:
            sent = _run(_udp_sender, udp, token, rate, args.duration)
            time.sleep(0.5)
            lat = rx.take()
            frac = len(lat) / max(1, 2 * sent)
            achieved = sent / args.duration
            ok = frac >= 0.99 and achieved >= 0.95 * rate and np.percentile(lat, 95) < 0.05
            print(
                f"  {rate:6.0f} Hz: sent {achieved:7.1f} frames/s, delivered {100 * frac:5.1f}% of "
                f"{2 * sent} msgs, {_stats(lat)} {'OK' if ok else 'saturated'}"
            )
            if ok:
                best = rate
            else:
                break
        print(f"highest sustained frame rate (both hands, >=99% delivered, p95 < 50 ms): {best:.0f} Hz")
        print(json.dumps({"cpu_count": os.cpu_count()}))
    finally:
        bridge.send_signal(signal.SIGINT)
        bridge.wait(timeout=10)
        rclpy.try_shutdown()  # first, so the spinning thread leaves its wait
        rx.thread.join(timeout=2)
        rx.executor.shutdown()


if __name__ == "__main__":
    main()
