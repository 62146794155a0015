"""reference_recorder node: record chosen topics into a rosbag2 bag (mcap default) with rosbags.

Subscriptions are ``raw=True``, so the bag holds the exact CDR bytes that came off the wire.
Ctrl-C / SIGTERM stop the recording, drain what was already received, and close the bag.
A crash (kill -9, OOM, power cut) loses at most the last ``flush_s`` seconds: the bag is flushed
to disk that often; ``python -m apr_capture.bag_repair BAG`` makes what is left readable.
"""

from __future__ import annotations

import importlib
import socket
import sys
import time
from pathlib import Path

import rclpy
from apr_hand.constants import SIDES
from apr_hand.node_cli import declare, parse_node_args, stop_on_signals
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from apr_hand import topics

from .bag_sink import FLUSH_S, BagSink
from .errors import RecorderError

SKELETON_TOPICS = [topics.absolute(topics.skeleton(s)) for s in SIDES]
PARAMS: dict[str, tuple[object, str]] = {
    "out": ("", "bag directory to create (must not exist)"),
    "topics": (SKELETON_TOPICS, "topics to record"),
    "storage": ("mcap", "'mcap' or 'sqlite3'"),
    "compression": ("zstd", "mcap chunk compression: 'zstd' or 'none'"),
    "device": ("Meta Quest 3", "capture device, stored in the bag metadata"),
    "capture_rate_hz": (0.0, "nominal capture rate, stored in the metadata (0: unknown)"),
    "notes": ("", "operator notes, stored in the metadata"),
    "synthetic": (False, "true when the data is synthetic (labelled so in the metadata)"),
    "source": ("", "what produced the stream (e.g. 'quest_bridge webxr'), stored in the metadata"),
    "max_messages": (0, "stop after this many messages (0: until Ctrl-C)"),
    "duration_s": (0.0, "stop after this many seconds (0: until Ctrl-C)"),
    "flush_s": (FLUSH_S, "write the bag through to disk at least this often (s): the crash-loss bound"),
}


def _msg_class(msgtype: str):
    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


class ReferenceRecorder(Node):
    """Subscribes (raw) to each topic once a publisher is discovered and writes into a BagSink."""

    def __init__(self, overrides=None) -> None:
        super().__init__("reference_recorder", parameter_overrides=overrides or [])
        self.p = declare(self, PARAMS)
        if not self.p["out"]:
            raise RecorderError("no output bag given: pass --out PATH (or -p out:=PATH)")
        metadata = {
            "device": self.p["device"],
            "capture_rate_hz": self.p["capture_rate_hz"],
            "notes": self.p["notes"],
            "synthetic": self.p["synthetic"],
            "source": self.p["source"],
            "topics": list(self.p["topics"]),
            "recorded_on": socket.gethostname(),
            "started_unix_s": time.time(),
            "recorder": "apr_capture.reference_recorder",
        }
        self.sink = BagSink(
            Path(self.p["out"]), self.p["storage"], self.p["compression"], metadata, float(self.p["flush_s"])
        )
        self.sink.write_metadata_message(time.time_ns())
        self.sink.flush()  # the bag's header, schemas and capture metadata are on disk from the start
        self.wanted = list(self.p["topics"])
        self.subs: dict[str, object] = {}
        self.seen: set[str] = set()
        self.received = 0
        self.lost = 0  # best-effort messages the middleware reported lost
        self.create_timer(0.05, self.discover)
        self.discover()

    def discover(self) -> None:
        """Subscribe to newly discovered topics with QoS compatible with all their publishers."""
        known = dict(self.get_topic_names_and_types())
        for topic in self.wanted:
            if topic in self.subs or topic not in known:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            msgtype = known[topic][0]
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=1000,
                reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
            )
            self.sink.add_topic(topic, msgtype)
            # matched: the subscription's own side of discovery (a publisher's subscriber count says only
            # that it found us), so a sender can wait for it before the first message; message_lost:
            # best-effort samples the middleware knows it dropped, reported at the end
            events = SubscriptionEventCallbacks(
                matched=lambda info, t=topic: self._on_matched(t, info),
                message_lost=lambda info, t=topic: self._on_lost(t, info),
            )
            self.subs[topic] = self.create_subscription(
                _msg_class(msgtype),
                topic,
                lambda data, t=topic: self.on_message(t, data),
                qos,
                raw=True,
                event_callbacks=events,
            )
            kind = "reliable" if reliable else "best-effort"
            self.get_logger().info(f"recording {topic} [{msgtype}, {kind}]")

    def _on_matched(self, topic: str, info) -> None:
        if info.current_count_change > 0:
            self.get_logger().info(f"matched {topic}: {info.current_count} publisher(s)")

    def _on_lost(self, topic: str, info) -> None:
        self.lost += int(info.total_count_change)
        self.get_logger().warning(f"the middleware lost {info.total_count_change} message(s) on {topic}")

    def on_message(self, topic: str, data: bytes) -> None:
        self.sink.write(topic, data, time.time_ns())
        self.received += 1
        if topic not in self.seen:
            self.seen.add(topic)
            self.get_logger().info(f"first message on {topic}")

    def run(self, stop: list[bool]) -> int:
        """Record until a signal sets ``stop[0]``, max_messages or duration_s; returns messages written."""
        dur, limit = float(self.p["duration_s"]), int(self.p["max_messages"])
        t_end = time.monotonic() + dur if dur > 0 else float("inf")
        try:
            while not stop[0] and time.monotonic() < t_end and not 0 < limit <= self.received:
                rclpy.spin_once(self, timeout_sec=0.05)
                self.sink.tick()
            # Drain: what the middleware already delivered goes into the bag before it is closed.
            deadline, last = time.monotonic() + 1.0, -1
            while self.received != last and time.monotonic() < deadline:
                last = self.received
                rclpy.spin_once(self, timeout_sec=0.02)
        finally:
            self.sink.close()
        lost = f" ({self.lost} reported lost by the middleware)" if self.lost else ""
        self.get_logger().info(f"wrote {self.received} messages to {self.sink.path}{lost}")
        return self.received


def main(argv: list[str] | None = None) -> None:
    """Console entry point: ``reference_recorder --out BAG [--topics T ...] [--storage sqlite3] ...``."""
    overrides, ros_argv = parse_node_args("reference_recorder", __doc__.splitlines()[0], PARAMS, argv)
    rclpy.init(args=ros_argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    try:
        node = ReferenceRecorder(overrides)
        node.run(stop)
        node.destroy_node()
    except RecorderError as exc:
        print(f"reference_recorder: error: {exc}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
