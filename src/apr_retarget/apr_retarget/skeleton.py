"""HandSkeleton messages (rclpy or rosbags objects alike, or ``apr_hand.skeleton_cdr.SkeletonFrame``s
decoded from their bytes) -> numpy arrays, validity and side."""

from __future__ import annotations

from typing import Any, Final

import numpy as np
from apr_hand.constants import SIDES
from apr_hand.openxr import NUM_JOINTS
from apr_hand.skeleton_cdr import SkeletonFrame

from apr_retarget.errors import InvalidFrameError

SKELETON_TYPE: Final[str] = "apr_msgs/msg/HandSkeleton"


def skeleton_positions(msg: Any) -> np.ndarray:
    """(26, 3) joint positions of one HandSkeleton message (or ``SkeletonFrame``), OpenXR order, metres."""
    if isinstance(msg, SkeletonFrame):
        return msg.positions
    return np.array([(p.position.x, p.position.y, p.position.z) for p in msg.poses], dtype=np.float64)


def skeleton_side(msg: Any) -> str:
    """'left' or 'right' from the handedness field (LEFT = 0, RIGHT = 1)."""
    h = int(msg.handedness)
    if h not in (0, 1):
        raise InvalidFrameError(f"handedness must be LEFT=0 or RIGHT=1, got {h}")
    return SIDES[h]


def frame_is_valid(msg: Any) -> bool:
    """True when the frame can be retargeted: tracked, all 26 joints valid (every joint is used)."""
    valid = msg.valid
    return bool(msg.tracked) and len(valid) == NUM_JOINTS and bool(np.all(np.asarray(valid, dtype=bool)))


def stamp_seconds(msg: Any) -> float:
    """Header stamp (capture time) in seconds."""
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
