"""Conversions between parsed hand frames and apr_msgs/HandSkeleton messages."""

from __future__ import annotations

import numpy as np
from apr_hand.openxr import NUM_JOINTS

from apr_msgs.msg import HandSkeleton

from .wire import HandFrame


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def hand_to_msg(
    hand: HandFrame, stamp_s: float, frame_id: str, out: HandSkeleton | None = None
) -> HandSkeleton:
    """Fill a HandSkeleton from a consistent HandFrame, stamped ``stamp_s`` (seconds).

    ``out`` reuses a message (every field is overwritten): building 26 Pose objects per message
    is the costliest step at high rates, and publish() copies the message before returning.
    """
    msg = HandSkeleton() if out is None else out
    ns = round(stamp_s * 1e9)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
    msg.header.frame_id = frame_id
    msg.handedness = hand.handedness
    msg.tracked = hand.tracked
    msg.confidence = float(hand.confidence)
    for pose, p, q in zip(msg.poses, hand.positions.tolist(), hand.orientations.tolist(), strict=True):
        pose.position.x, pose.position.y, pose.position.z = p
        o = pose.orientation
        o.x, o.y, o.z, o.w = q
    msg.radii = hand.radii.astype(np.float32)
    msg.valid = [bool(v) for v in hand.valid]
    return msg


def msg_to_hand(msg: HandSkeleton) -> HandFrame:
    """HandSkeleton -> HandFrame (arrays in OpenXR joint order, REP-103 axes)."""
    pos = np.array([(p.position.x, p.position.y, p.position.z) for p in msg.poses], dtype=np.float64)
    quat = np.array(
        [(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w) for p in msg.poses],
        dtype=np.float64,
    )
    return HandFrame(
        handedness=int(msg.handedness),
        tracked=bool(msg.tracked),
        confidence=float(msg.confidence),
        positions=pos.reshape(NUM_JOINTS, 3),
        orientations=quat.reshape(NUM_JOINTS, 4),
        radii=np.asarray(msg.radii, dtype=np.float32),
        valid=np.asarray(msg.valid, dtype=bool),
    )


def msg_to_dict(msg: HandSkeleton) -> dict:
    """JSON-friendly dump of a HandSkeleton (tests and debugging)."""
    h = msg_to_hand(msg)
    return {
        "stamp_ns": stamp_to_ns(msg.header.stamp),
        "frame_id": msg.header.frame_id,
        "handedness": h.handedness,
        "tracked": h.tracked,
        "confidence": h.confidence,
        "positions": h.positions.tolist(),
        "orientations": h.orientations.tolist(),
        "radii": h.radii.tolist(),
        "valid": h.valid.tolist(),
    }
