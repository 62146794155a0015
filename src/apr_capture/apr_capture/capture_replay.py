"""capture_replay node: play a JSON-lines capture or a bag at its original rate.

Into the skeleton topics directly (default), or over UDP into a running quest_bridge (``--udp
HOST:PORT --token T``), which exercises the bridge's whole input path. Frames are re-timed to
"now" so the bridge's clock checks pass and stamps look live.
"""

from __future__ import annotations

import json
import socket
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from apr_hand.constants import SIDES
from apr_hand.node_cli import DEFAULT_NAMESPACE, declare, parse_node_args, stop_on_signals
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions

from apr_hand import topics
from apr_msgs.msg import HandSkeleton

from .axes import from_rep103
from .bag_types import HAND_SKELETON, typestore
from .errors import ReplayError, WireFormatError
from .skeleton_msg import hand_to_msg
from .wire import hand_to_wire, parse_frame

PARAMS: dict[str, tuple[object, str]] = {
    "input": ("", "capture to play: a .jsonl file of wire frames, or a bag directory"),
    "udp": ("", "HOST:PORT of a quest_bridge UDP input; empty: publish the topics directly"),
    "token": ("", "the bridge's pairing token (UDP mode)"),
    "speed": (1.0, "playback speed factor (1.0: original rate)"),
    "loop": (False, "replay forever"),
    "topic_prefix": (
        topics.HANDS,
        "topics are <prefix>/left/skeleton and <prefix>/right/skeleton (relative: under the namespace)",
    ),
    "frame_id": ("quest_local", "frame_id when a frame names none (topic mode)"),
    "wait_subscribers_s": (5.0, "topic mode: wait up to this long for a subscriber on each topic"),
}


@dataclass
class TimedFrame:
    """One wire frame (a dict) and its original capture time."""

    t: float
    wire: dict


def read_jsonl(path: Path) -> list[TimedFrame]:
    """Wire frames of a JSON-lines capture (blank lines and '#' comments skipped)."""
    frames = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        try:
            obj = json.loads(line)
            frames.append(TimedFrame(float(obj["t"]), obj))
        except (ValueError, KeyError, TypeError) as exc:
            raise ReplayError(f"{path}:{n}: not a wire frame ({exc}); see docs/capture.md") from None
    return frames


def read_bag(path: Path) -> list[TimedFrame]:
    """HandSkeleton messages of a bag, turned back into one-hand wire frames (OpenXR axes)."""
    from rosbags.highlevel import AnyReader

    frames = []
    with AnyReader([path], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.msgtype == HAND_SKELETON]
        if not conns:
            raise ReplayError(f"{path} has no {HAND_SKELETON} topics to replay")
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            frames.append(TimedFrame(t, skeleton_to_wire(msg, t)))
    return sorted(frames, key=lambda f: f.t)


def skeleton_to_wire(msg, t: float) -> dict:
    """A deserialised HandSkeleton (rosbags) -> a one-hand wire frame in OpenXR axes."""
    hand = SIDES[msg.handedness]
    if not msg.tracked:
        return {"v": 1, "t": t, "source": "openxr", "hands": [{"hand": hand, "tracked": False}]}
    pos = np.array([(p.position.x, p.position.y, p.position.z) for p in msg.poses])
    quat = np.array([(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w) for p in msg.poses])
    pos_xr, quat_xr = from_rep103(pos, quat, "openxr")
    wire_hand = hand_to_wire(
        hand,
        pos_xr,
        quat_xr,
        np.asarray(msg.radii),
        np.asarray(msg.valid),
        True,
        float(msg.confidence),
        decimals=9,
    )
    return {"v": 1, "t": t, "source": "openxr", "frame": msg.header.frame_id or None, "hands": [wire_hand]}


def load_capture(path: Path) -> list[TimedFrame]:
    """A .jsonl capture or a bag directory/file, sorted by capture time."""
    if not path.exists():
        raise ReplayError(f"capture {path} does not exist")
    frames = read_jsonl(path) if path.suffix == ".jsonl" else read_bag(path)
    if not frames:
        raise ReplayError(f"capture {path} holds no frames")
    return frames


def schedule(frames: list[TimedFrame], speed: float, start: float) -> Iterator[tuple[float, TimedFrame]]:
    """(wall time due, frame) pairs: the original spacing divided by ``speed``, from ``start``."""
    if speed <= 0:
        raise ReplayError(f"speed must be > 0, got {speed}")
    t0 = frames[0].t
    for f in frames:
        yield start + (f.t - t0) / speed, f


def retimed(frame: TimedFrame, due: float) -> dict:
    """The wire frame with its capture time replaced by ``due`` (and no stale 'frame' None)."""
    wire = {k: v for k, v in frame.wire.items() if v is not None}
    wire["t"] = due
    return wire


def send_udp(
    frames: list[TimedFrame],
    addr: tuple[str, int],
    token: str,
    speed: float = 1.0,
    stop: list[bool] | None = None,
    received: Callable[[], int] | None = None,
    window: int = 32,
    window_timeout_s: float = 60.0,
) -> int:
    """Send frames to a quest_bridge UDP port at their original rate; returns frames sent.

    ``received`` (the bridge's count of frames it has taken, e.g. from its status) turns on flow
    control: at most ``window`` frames are ever in flight, so a busy bridge delays the replay instead
    of the kernel dropping datagrams from a full buffer. Stamps stay on the capture's schedule."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0
    for due, frame in schedule(frames, speed, time.time() + 0.05):
        if stop and stop[0]:
            break
        if received is not None and sent >= window:
            deadline = time.monotonic() + window_timeout_s
            while sent - received() >= window:
                if time.monotonic() > deadline:
                    raise ReplayError(f"the bridge took no frame for {window_timeout_s} s: is it running?")
                time.sleep(0.002)
        time.sleep(max(0.0, due - time.time()))
        wire = retimed(frame, due)
        wire["token"] = token
        sock.sendto(json.dumps(wire, separators=(",", ":")).encode(), addr)
        sent += 1
    sock.close()
    return sent


class CaptureReplay(Node):
    """Topic mode: parse each frame (same parser as the bridge) and publish it at its time."""

    def __init__(self, overrides=None) -> None:
        super().__init__("capture_replay", namespace=DEFAULT_NAMESPACE, parameter_overrides=overrides or [])
        self.p = declare(self, PARAMS)
        self.last_stamp: float | None = None  # capture stamp (s) of the last frame published
        self.pubs = {
            side: self.create_publisher(
                HandSkeleton,
                topics.skeleton(SIDES[side], self.p["topic_prefix"]),
                qos_profile_sensor_data,
            )
            for side in (0, 1)
        }

    def wait_for_subscribers(self) -> None:
        deadline = time.monotonic() + float(self.p["wait_subscribers_s"])
        while time.monotonic() < deadline and any(
            p.get_subscription_count() == 0 for p in self.pubs.values()
        ):
            time.sleep(0.02)

    def play(self, frames: list[TimedFrame], stop: list[bool]) -> int:
        published = 0
        self.last_stamp = None
        for due, frame in schedule(frames, float(self.p["speed"]), time.time() + 0.05):
            if stop[0]:
                break
            time.sleep(max(0.0, due - time.time()))
            try:
                parsed = parse_frame(retimed(frame, due))
            except WireFormatError as exc:
                self.get_logger().warning(f"skipping a bad frame: {exc}")
                continue
            for hand in parsed.hands:
                self.pubs[hand.handedness].publish(
                    hand_to_msg(hand, due, parsed.frame_id or self.p["frame_id"])
                )
                published += 1
            self.last_stamp = due
        return published


def main(argv: list[str] | None = None) -> None:
    """Console entry point: ``capture_replay --input CAPTURE [--udp HOST:PORT --token T] [--speed S]``."""
    overrides, ros_argv = parse_node_args("capture_replay", __doc__.splitlines()[0], PARAMS, argv)
    rclpy.init(args=ros_argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    node = CaptureReplay(overrides)
    try:
        if not node.p["input"]:
            raise ReplayError("no capture given: pass --input FILE.jsonl or --input BAG_DIR")
        frames = load_capture(Path(str(node.p["input"])))
        while not stop[0]:
            if node.p["udp"]:
                host, _, port = str(node.p["udp"]).rpartition(":")
                n = send_udp(
                    frames,
                    (host or "127.0.0.1", int(port)),
                    str(node.p["token"]),
                    float(node.p["speed"]),
                    stop,
                )
            else:
                node.wait_for_subscribers()
                n = node.play(frames, stop)
            # the newest stamp sent: a consumer paced by stamps (hand_mirror pace:=input) is done there
            last = ""
            if not node.p["udp"] and node.last_stamp is not None:
                last = f", the last stamped {node.last_stamp:.6f}"
            node.get_logger().info(f"replayed {n} {'frames' if node.p['udp'] else 'messages'}{last}")
            if not node.p["loop"]:
                break
    except ReplayError as exc:
        print(f"capture_replay: error: {exc}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
