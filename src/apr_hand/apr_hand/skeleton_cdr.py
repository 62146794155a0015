"""apr_msgs/HandSkeleton straight from its serialized bytes (a raw rclpy subscription), in numpy.

rclpy turns each received HandSkeleton into 26 Pose, 26 Point and 26 Quaternion Python objects:
~0.55 ms a message here, 0.08 of a core for one 144 Hz stream (two hands at 72 Hz) in every node
that subscribes. Read from its bytes the same message costs ~15 µs. A subscriber that needs only
arrays (the mirror, the retargeter) asks rclpy for the bytes (``raw=True``) and decodes them here.

The layout is ROS 2's: a 4-byte encapsulation header (CDR, little endian: ``00 01 00 00``), then the
fields in message order, each aligned to its size from the start of the data (XCDR1, what
rmw_fastrtps and rmw_cyclonedds write for this message): ``header`` (``int32 sec``, ``uint32
nanosec``, ``string frame_id`` as a uint32 length with its NUL and the bytes), ``uint8 handedness``,
``bool tracked``, ``float32 confidence``, ``Pose[26]`` (7 float64 each: position x y z, orientation
x y z w), ``float32[26] radii``, ``bool[26] valid``, and on the wire up to 3 bytes of padding to a
multiple of 4. ``tests/test_skeleton_cdr.py`` checks it against rclpy's own serializer and against
what a publisher process sends.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Final

import numpy as np

from apr_hand.openxr import NUM_JOINTS

CDR_LE: Final[bytes] = b"\x00\x01"  # the encapsulation kind: plain CDR, little endian
MAX_FRAME_ID: Final[int] = 256  # bytes; a longer frame_id is not a tracking frame's name


class SkeletonDecodeError(ValueError):
    """Bytes that are not a HandSkeleton this decoder reads (the message says why)."""


@dataclass(frozen=True)
class SkeletonFrame:
    """One HandSkeleton's fields as arrays (OpenXR joint order, REP-103 axes of ``frame_id``)."""

    stamp_ns: int
    frame_id: str
    handedness: int
    tracked: bool
    confidence: float
    positions: np.ndarray  # (26, 3) float64
    orientations: np.ndarray  # (26, 4) float64, x y z w
    radii: np.ndarray  # (26,) float32
    valid: np.ndarray  # (26,) bool


def _align(offset: int, size: int) -> int:
    return (offset + size - 1) // size * size


def decode_skeleton(raw: bytes) -> SkeletonFrame:
    """A HandSkeleton's serialized bytes -> ``SkeletonFrame``; SkeletonDecodeError when they are not one."""
    data = memoryview(raw)
    if len(data) < 16 or bytes(data[:2]) != CDR_LE:
        raise SkeletonDecodeError(f"{len(data)} bytes, not a little-endian CDR message")
    body = data[4:]
    sec, nanosec, length = struct.unpack_from("<iII", body, 0)
    if not 1 <= length <= MAX_FRAME_ID or 12 + length > len(body):
        raise SkeletonDecodeError(f"frame_id of {length} bytes in a {len(body)}-byte message")
    frame_id = bytes(body[12 : 12 + length - 1]).decode("utf-8", errors="replace")
    at = 12 + length
    poses_at = _align(_align(at + 2, 4) + 4, 8)
    radii_at = poses_at + NUM_JOINTS * 7 * 8
    valid_at = radii_at + NUM_JOINTS * 4
    need = valid_at + NUM_JOINTS
    if not need <= len(body) <= need + 3:  # DDS pads a message on the wire to a multiple of 4 bytes
        raise SkeletonDecodeError(
            f"{len(body)} bytes of data, a HandSkeleton has {need} (+ up to 3 of padding)"
        )
    handedness, tracked = body[at], body[at + 1]
    (confidence,) = struct.unpack_from("<f", body, _align(at + 2, 4))
    poses = np.frombuffer(body, "<f8", NUM_JOINTS * 7, poses_at).reshape(NUM_JOINTS, 7)
    return SkeletonFrame(
        stamp_ns=sec * 1_000_000_000 + nanosec,
        frame_id=frame_id,
        handedness=int(handedness),
        tracked=bool(tracked),
        confidence=float(confidence),
        positions=poses[:, :3].copy(),
        orientations=poses[:, 3:].copy(),
        radii=np.frombuffer(body, "<f4", NUM_JOINTS, radii_at).copy(),
        valid=np.frombuffer(body, np.uint8, NUM_JOINTS, valid_at).astype(bool),
    )
