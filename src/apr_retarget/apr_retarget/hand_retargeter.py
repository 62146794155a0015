"""hand_retargeter node: /apr/hands/{left,right}/skeleton -> /apr/hands/{left,right}/joint_states.

A thin rclpy shell around ``apr_retarget.retarget.StreamRetargeter``. Per incoming HandSkeleton:
  * valid frame (tracked, all 26 joints valid): retargeted, one sensor_msgs/JointState published with
    the 24 Shadow joint names (``lh_``/``rh_`` prefixed, HAND_JOINTS order), positions in rad
    (clamped to the limits), the skeleton's header (capture stamp, frame_id); ``effort`` = which
    joints the unclamped angle put at a limit (-1 lower, +1 upper, 0 inside or not driven:
    ``apr_hand.limits.limit_sides``, limit_audit's test; the headset page tints them); velocity empty.
  * invalid frame (untracked, any joint invalid, NaN poses, or the other hand's handedness):
    nothing is published for it (subscribers see a gap in the stamps, which the
    dataset builder splits on) and it never becomes the wrist reference.
Parameters: ``wrist_attenuation`` (0.8), ``wrist_reference`` ("first": first valid frame of each hand,
the paper's choice; "palm_down": a fixed neutral pose, palm down, fingers along +x of the tracking
frame), ``thumb_split`` ("least_strain"; "overflow": see ``apr_retarget.thumb``), the four topic
names (relative to the node's namespace, default ``/apr``).
QoS: sensor data (best effort, keep last 5) both ways; ``queue_depth`` keeps more (replays on a busy machine).
"""

from __future__ import annotations

import sys
import time

import numpy as np
import rclpy
from apr_hand.node_cli import DEFAULT_NAMESPACE, declare, parse_node_args, stop_on_signals
from apr_hand.qos import sensor_qos
from apr_hand.skeleton_cdr import SkeletonDecodeError, decode_skeleton
from apr_hand.spec import HAND_JOINTS, SIDES, prefixed
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from apr_hand import topics
from apr_msgs.msg import HandSkeleton
from apr_retarget.errors import InvalidFrameError, RetargetInputError
from apr_retarget.retarget import StreamRetargeter, check_thumb_split
from apr_retarget.skeleton import frame_is_valid, skeleton_positions, skeleton_side
from apr_retarget.thumb import DEFAULT_THUMB_SPLIT, THUMB_SPLITS
from apr_retarget.wrist import PALM_DOWN_REFERENCE, WRIST_ATTENUATION

REFERENCES = ("first", "palm_down")
PARAMS: dict[str, tuple[object, str]] = {
    "wrist_attenuation": (WRIST_ATTENUATION, "factor on the retargeted wrist angles (paper: 0.8)"),
    "wrist_reference": ("first", f"neutral wrist pose: one of {REFERENCES}"),
    "thumb_split": (DEFAULT_THUMB_SPLIT, f"how THJ4 + THJ3 (one axis) is shared: one of {THUMB_SPLITS}"),
    "queue_depth": (
        5,
        "frames kept per topic, both ways (best effort): 5, sensor data's, keeps only the "
        "newest for live use; a replay that must keep every frame on a busy machine asks for more",
    ),
    **{
        f"{side}_skeleton_topic": (
            topics.skeleton(side),
            f"{side} HandSkeleton input (relative: under the namespace)",
        )
        for side in SIDES
    },
    **{
        f"{side}_joint_state_topic": (
            topics.joint_states(side),
            f"{side} JointState output (relative: under the namespace)",
        )
        for side in SIDES
    },
}


def stream_retargeters(attenuation: float, reference: str, thumb_split: str) -> dict[str, StreamRetargeter]:
    """One ``StreamRetargeter`` a hand from this node's parameters (``hand_mirror retarget:=inline``
    makes its own the same way); ValueError naming the choices for a bad ``wrist_reference`` or split."""
    if reference not in REFERENCES:
        raise ValueError(f"wrist_reference must be one of {REFERENCES}, got {reference!r}")
    split = check_thumb_split(thumb_split)  # RetargetInputError (a ValueError)
    return {
        side: StreamRetargeter(
            side, attenuation, PALM_DOWN_REFERENCE[side] if reference == "palm_down" else None, split
        )
        for side in SIDES
    }


def retarget_frame(retargeter: StreamRetargeter, side: str, frame) -> tuple[np.ndarray, np.ndarray]:
    """A skeleton frame of ``side`` -> (24,) clamped angles and (24,) limit flags
    (``StreamRetargeter.with_limits``); InvalidFrameError for an untracked, partly invalid or other
    hand's frame, RetargetInputError for NaN poses in a frame marked valid."""
    if not frame_is_valid(frame) or skeleton_side(frame) != side:
        raise InvalidFrameError("untracked, a joint invalid, or the other hand's frame")
    return retargeter.with_limits(skeleton_positions(frame))


class HandRetargeter(Node):
    """Retargets both hands' skeleton streams to Shadow Hand joint states."""

    def __init__(self, overrides=None) -> None:
        super().__init__("hand_retargeter", namespace=DEFAULT_NAMESPACE, parameter_overrides=overrides or [])
        p = declare(self, PARAMS)
        attenuation = float(p["wrist_attenuation"])
        reference = str(p["wrist_reference"])
        self._retargeters = stream_retargeters(attenuation, reference, str(p["thumb_split"]))
        depth = int(p["queue_depth"])
        if depth < 1:
            raise ValueError(f"queue_depth must be >= 1, got {depth}")
        qos = sensor_qos(depth)
        self._joint_pubs: dict[str, object] = {}
        self._names = {side: prefixed(side, HAND_JOINTS) for side in SIDES}
        self.frames = {side: 0 for side in SIDES}
        self.skipped = {side: 0 for side in SIDES}
        self.compute_s = 0.0
        for side in SIDES:
            in_topic, out_topic = p[f"{side}_skeleton_topic"], p[f"{side}_joint_state_topic"]
            self._joint_pubs[side] = self.create_publisher(JointState, out_topic, qos)
            self.create_subscription(  # raw: decoded in numpy (apr_hand.skeleton_cdr), 7 µs not 550
                HandSkeleton, in_topic, lambda raw, s=side: self._on_skeleton(s, raw), qos, raw=True
            )
        self.get_logger().info(f"retargeting both hands (wrist reference {reference}, x{attenuation})")

    def _on_skeleton(self, side: str, raw: bytes) -> None:
        t0 = time.perf_counter()
        try:
            msg = decode_skeleton(raw)
        except SkeletonDecodeError as exc:
            self.skipped[side] += 1
            self.get_logger().warning(f"{side}: not a HandSkeleton: {exc}", throttle_duration_sec=5.0)
            return
        try:
            q, at_limit = retarget_frame(self._retargeters[side], side, msg)
        except RetargetInputError as exc:  # InvalidFrameError, or NaN poses in a frame marked valid
            self.skipped[side] += 1
            self.get_logger().debug(f"{side} frame not retargeted: {exc}")
            return
        self.compute_s += time.perf_counter() - t0
        out = JointState()
        out.header.stamp.sec, out.header.stamp.nanosec = divmod(msg.stamp_ns, 1_000_000_000)
        out.header.frame_id = msg.frame_id
        out.name = self._names[side]
        out.position = q.tolist()
        out.effort = at_limit.astype(float).tolist()
        self._joint_pubs[side].publish(out)
        self.frames[side] += 1

    def summary(self) -> str:
        """Frames retargeted / skipped per hand and mean compute time per frame."""
        n = sum(self.frames.values())
        mean_ms = 1e3 * self.compute_s / n if n else 0.0
        return f"retargeted {self.frames}, skipped invalid {self.skipped}, compute {mean_ms:.3f} ms/frame"


def main(argv: list[str] | None = None) -> int:
    """Entry point (``hand_retargeter`` / ``python -m apr_retarget.hand_retargeter``)."""
    overrides, ros_argv = parse_node_args("hand_retargeter", __doc__.splitlines()[0], PARAMS, argv)
    # Our own SIGINT/SIGTERM handling: rclpy's would shut the context down mid-take.
    rclpy.init(args=ros_argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    try:
        node = HandRetargeter(overrides)
    except ValueError as exc:  # a bad parameter: say which, no traceback
        print(f"hand_retargeter: error: {exc}", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 2
    try:
        while not stop[0] and rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
    finally:
        node.get_logger().info(node.summary())
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
