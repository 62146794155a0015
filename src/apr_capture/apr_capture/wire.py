"""The bridge's JSON wire format: parse and validate one capture frame into REP-103 hand frames.

One frame is a JSON object (UTF-8, at most ``WireLimits.max_frame_bytes``)::

    {"v": 1, "t": 1718000000.0333, "source": "webxr", "frame": "quest_local",
     "hands": [{"hand": "left", "tracked": true, "confidence": 1.0,
                "joints": [[x, y, z, qx, qy, qz, qw, radius], ... or null, ...]}, ...]}

- ``t``: capture time in seconds (Unix epoch of the sender's clock; the WebXR page syncs its clock
  to the bridge's). ``source``: ``openxr`` (default) / ``webxr`` (both right-handed, +Y up, -Z
  forward) or ``unity`` (left-handed, +Z forward; 26 joints in Unity's Wrist, Palm, ... order).
- ``hands``: one or two hands with distinct ``hand`` ("left"/"right"). ``tracked`` defaults to true;
  an untracked hand needs no joints. ``joints`` has 26 entries (OpenXR order, or Unity order for
  ``unity``) or 25 (WebXR order, no palm: the palm is synthesised). A ``null`` joint is invalid.
  Positions in metres, quaternions (x, y, z, w), radius in metres.

:func:`parse_frame` never raises anything but :class:`WireFormatError` subclasses and only returns
frames that satisfy :meth:`HandFrame.is_consistent`. Time-dependent checks (monotonic, future,
rate) are the bridge's (``bridge_core``), since they need state and a clock.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from apr_hand.constants import SIDES
from apr_hand.openxr import JOINT_INDEX, NUM_JOINTS, OPENXR_JOINTS, PALM, WRIST

from .axes import SOURCE_AXES, convert_orientations, convert_positions
from .errors import (
    AbsurdValueError,
    JointCountError,
    MalformedFrameError,
    NonFiniteValueError,
    OversizedFrameError,
    TimestampError,
    WireFormatError,
)
from .palm import synthesize_palm

WIRE_VERSION: Final[int] = 1
SOURCES: Final[tuple[str, ...]] = tuple(SOURCE_AXES)
NUM_WEBXR_JOINTS: Final[int] = NUM_JOINTS - 1
# Unity XR Hands (XRHandJointID) lists Wrist before Palm; otherwise the OpenXR order.
UNITY_TO_OPENXR: Final[tuple[int, ...]] = (1, 0) + tuple(range(2, NUM_JOINTS))
_FRAME_ID_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_/]{0,63}$")
_IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


@dataclass(frozen=True)
class WireLimits:
    """Bounds a frame must respect; anything outside is rejected with a typed error."""

    max_frame_bytes: int = 65536
    """Largest accepted frame (encoded bytes); two full hands are ~4 KB."""
    max_abs_position: float = 10.0
    """Largest |coordinate| in metres from the tracking origin."""
    max_hand_extent: float = 0.5
    """Largest distance of any joint from the wrist, metres (a hand is ~0.2 m long)."""
    max_radius: float = 0.1
    """Largest joint radius, metres."""
    quat_norm_tolerance: float = 0.1
    """Accepted | |q| - 1 |; the quaternion is renormalised afterwards."""
    max_timestamp: float = 1.0e11
    """Timestamps are seconds: values above this are milli/nanoseconds by mistake."""


DEFAULT_LIMITS: Final[WireLimits] = WireLimits()


@dataclass(frozen=True)
class HandFrame:
    """One hand in REP-103 axes, OpenXR joint order (index i is ``OPENXR_JOINTS[i]``)."""

    handedness: int
    """``apr_hand.openxr.LEFT`` or ``apr_hand.openxr.RIGHT``."""
    tracked: bool
    confidence: float
    positions: np.ndarray
    """(26, 3) float64 metres; zeros where invalid."""
    orientations: np.ndarray
    """(26, 4) float64 unit quaternions (x, y, z, w); identity where invalid."""
    radii: np.ndarray
    """(26,) float32 metres; zero where invalid."""
    valid: np.ndarray
    """(26,) bool."""

    def is_consistent(self) -> bool:
        """The invariant every published skeleton satisfies (never stale poses when untracked)."""
        ok = (
            self.handedness in (0, 1)
            and self.positions.shape == (NUM_JOINTS, 3)
            and self.orientations.shape == (NUM_JOINTS, 4)
            and self.radii.shape == (NUM_JOINTS,)
            and self.valid.shape == (NUM_JOINTS,)
            and self.valid.dtype == np.bool_
            and bool(np.isfinite(self.positions).all())
            and bool(np.isfinite(self.orientations).all())
            and bool(np.isfinite(self.radii).all())
            and 0.0 <= self.confidence <= 1.0
            and bool(np.allclose(np.linalg.norm(self.orientations, axis=1), 1.0, atol=1e-6))
        )
        if not ok:
            return False
        if not self.tracked:
            return not self.valid.any() and self.confidence == 0.0 and not self.positions.any()
        inv = ~self.valid
        return bool(self.valid.any()) and not self.positions[inv].any() and not self.radii[inv].any()


@dataclass(frozen=True)
class CaptureFrame:
    """One parsed wire frame: capture time and one or two hands."""

    t: float
    source: str
    frame_id: str | None
    hands: tuple[HandFrame, ...]


def lost_hand(handedness: int) -> HandFrame:
    """The skeleton published on tracking loss: untracked, every joint invalid, no pose data."""
    return HandFrame(
        handedness=handedness,
        tracked=False,
        confidence=0.0,
        positions=np.zeros((NUM_JOINTS, 3)),
        orientations=np.tile(_IDENTITY, (NUM_JOINTS, 1)),
        radii=np.zeros(NUM_JOINTS, dtype=np.float32),
        valid=np.zeros(NUM_JOINTS, dtype=bool),
    )


def _reject_constant(name: str) -> float:
    raise NonFiniteValueError(f"frame contains {name}; send finite numbers only (drop the frame instead)")


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MalformedFrameError(f"{what} must be a number, got {type(value).__name__}")
    try:
        out = float(value)
    except OverflowError:
        raise NonFiniteValueError(f"{what} overflows a float") from None
    if not math.isfinite(out):
        raise NonFiniteValueError(f"{what} is {out}; send finite numbers only")
    return out


def decode_json(data: bytes | str, limits: WireLimits = DEFAULT_LIMITS) -> dict:
    """Bytes/str -> JSON object, enforcing the size bound and rejecting NaN/Infinity literals."""
    size = len(data.encode("utf-8", "surrogatepass") if isinstance(data, str) else data)
    if size > limits.max_frame_bytes:
        raise OversizedFrameError(
            f"frame is {size} bytes, limit is {limits.max_frame_bytes} (parameter max_frame_bytes)"
        )
    try:
        text = data.decode("utf-8") if isinstance(data, bytes | bytearray) else data
        obj = json.loads(text, parse_constant=_reject_constant)
    except WireFormatError:
        raise
    except (UnicodeDecodeError, ValueError, RecursionError, TypeError) as exc:
        raise MalformedFrameError(f"frame is not valid UTF-8 JSON: {str(exc)[:120]}") from None
    if not isinstance(obj, dict):
        raise MalformedFrameError(f"frame must be a JSON object, got {type(obj).__name__}")
    return obj


def _joint_arrays(joints: Any, source: str, hand: str, limits: WireLimits):
    if not isinstance(joints, list):
        raise MalformedFrameError(f"{hand} hand: 'joints' must be a list of 25 or 26 joints")
    n = len(joints)
    if n not in (NUM_JOINTS, NUM_WEBXR_JOINTS):
        raise JointCountError(
            f"{hand} hand has {n} joints; send 26 (OpenXR/Unity order) or 25 (WebXR order, no palm)"
        )
    valid = np.array([j is not None for j in joints], dtype=bool)
    rows = [j for j in joints if j is not None]
    for i, joint in enumerate(joints):
        if joint is not None and (type(joint) is not list or len(joint) != 8):
            raise MalformedFrameError(f"{hand} joint {i} must be [x, y, z, qx, qy, qz, qw, radius] or null")
    if not {type(v) for row in rows for v in row} <= {int, float}:  # bool and str are not numbers
        raise MalformedFrameError(f"{hand} joints must hold numbers only")
    try:
        vals = np.array(rows, dtype=np.float64).reshape(len(rows), 8)
    except OverflowError:
        raise NonFiniteValueError(f"{hand} joint value overflows a float") from None
    where = np.flatnonzero(valid)
    if not np.isfinite(vals).all():
        bad = where[np.argmax(~np.isfinite(vals).all(axis=1))]
        raise NonFiniteValueError(f"{hand} joint {bad} holds NaN/Inf; send finite numbers only")
    far = np.abs(vals[:, :3]).max(axis=1, initial=0.0) > limits.max_abs_position
    if far.any():
        raise AbsurdValueError(
            f"{hand} joint {where[np.argmax(far)]} is over {limits.max_abs_position} m from the origin"
        )
    qn = np.linalg.norm(vals[:, 3:7], axis=1)
    off = np.abs(qn - 1.0) > limits.quat_norm_tolerance
    if off.any():
        k = int(np.argmax(off))
        raise AbsurdValueError(
            f"{hand} joint {where[k]} quaternion has norm {qn[k]:.3g}; send unit quaternions"
        )
    r = vals[:, 7]
    out_of_range = (r < 0.0) | (r > limits.max_radius)
    if out_of_range.any():
        k = int(np.argmax(out_of_range))
        raise AbsurdValueError(f"{hand} joint {where[k]} radius {r[k]} m is outside [0, {limits.max_radius}]")
    pos = np.zeros((n, 3))
    quat = np.tile(_IDENTITY, (n, 1))
    rad = np.zeros(n)
    pos[valid], quat[valid], rad[valid] = vals[:, :3], vals[:, 3:7] / qn[:, None], r
    if n == NUM_JOINTS:
        if source == "unity":
            order = list(UNITY_TO_OPENXR)
            pos, quat, rad, valid = pos[order], quat[order], rad[order], valid[order]
        return pos, quat, rad, valid
    # 25 WebXR joints: insert the synthesised palm at index 0.
    mc, px = JOINT_INDEX["middle_metacarpal"] - 1, JOINT_INDEX["middle_proximal"] - 1
    palm_ok = bool(valid[mc] and valid[px])
    palm_p, palm_q = synthesize_palm(pos[mc], pos[px], quat[mc]) if palm_ok else (np.zeros(3), _IDENTITY)
    palm_r = rad[mc] if palm_ok else 0.0
    return (
        np.vstack([palm_p, pos]),
        np.vstack([palm_q, quat]),
        np.concatenate([[palm_r], rad]),
        np.concatenate([[palm_ok], valid]),
    )


def _parse_hand(obj: Any, source: str, limits: WireLimits) -> HandFrame:
    if not isinstance(obj, dict):
        raise MalformedFrameError("each entry of 'hands' must be an object")
    name = obj.get("hand")
    if name not in SIDES:
        raise MalformedFrameError(f"'hand' must be 'left' or 'right', got {str(name)[:20]!r}")
    handedness = SIDES.index(name)
    tracked = obj.get("tracked", True)
    if not isinstance(tracked, bool):
        raise MalformedFrameError(f"{name} hand: 'tracked' must be true or false")
    if not tracked:
        return lost_hand(handedness)
    confidence = _number(obj.get("confidence", 1.0), f"{name} confidence")
    if not 0.0 <= confidence <= 1.0:
        raise AbsurdValueError(f"{name} hand confidence {confidence} is outside [0, 1]")
    pos, quat, rad, valid = _joint_arrays(obj.get("joints"), source, name, limits)
    if not valid.any():
        return lost_hand(handedness)
    pos, quat = convert_positions(pos, SOURCE_AXES[source]), convert_orientations(quat, SOURCE_AXES[source])
    pos[~valid], quat[~valid], rad[~valid] = 0.0, _IDENTITY, 0.0
    if valid[WRIST]:
        extent = float(np.linalg.norm(pos[valid] - pos[WRIST], axis=1).max())
        if extent > limits.max_hand_extent:
            raise AbsurdValueError(
                f"{name} hand spans {extent:.2f} m from the wrist (limit {limits.max_hand_extent} m)"
            )
    return HandFrame(handedness, True, confidence, pos, quat, rad.astype(np.float32), valid)


def parse_frame(data: bytes | str | dict, limits: WireLimits = DEFAULT_LIMITS) -> CaptureFrame:
    """Parse one wire frame (bytes, str or an already-decoded object) into REP-103 hands."""
    obj = data if isinstance(data, dict) else decode_json(data, limits)
    version = obj.get("v", WIRE_VERSION)
    if version != WIRE_VERSION or isinstance(version, bool):
        raise MalformedFrameError(f"unsupported wire version {str(version)[:20]!r}; this bridge speaks v1")
    if "t" not in obj:
        raise TimestampError("frame has no capture time 't' (seconds)")
    try:
        t = _number(obj["t"], "t")
    except MalformedFrameError as exc:
        raise TimestampError(str(exc)) from None
    except NonFiniteValueError as exc:
        raise TimestampError(str(exc)) from None
    if not 0.0 < t < limits.max_timestamp:
        raise TimestampError(f"t={t} is not a capture time in seconds since the epoch")
    source = obj.get("source", "openxr")
    if source not in SOURCES:
        raise MalformedFrameError(f"'source' must be one of {SOURCES}, got {str(source)[:20]!r}")
    frame_id = obj.get("frame")
    if frame_id is not None and (not isinstance(frame_id, str) or not _FRAME_ID_RE.match(frame_id)):
        raise MalformedFrameError("'frame' must be a ROS frame id (letters, digits, _ and /, <= 64 chars)")
    hands_obj = obj.get("hands")
    if not isinstance(hands_obj, list) or not 1 <= len(hands_obj) <= 2:
        raise MalformedFrameError("'hands' must be a list of one or two hands")
    hands = tuple(_parse_hand(h, source, limits) for h in hands_obj)
    if len({h.handedness for h in hands}) != len(hands):
        raise MalformedFrameError("both hands in a frame have the same 'hand'; send one left and one right")
    return CaptureFrame(t=t, source=source, frame_id=frame_id, hands=hands)


def hand_to_wire(
    hand: str,
    positions: np.ndarray | None,
    quats: np.ndarray | None = None,
    radii: np.ndarray | None = None,
    valid: np.ndarray | None = None,
    tracked: bool = True,
    confidence: float = 1.0,
    decimals: int = 5,
) -> dict:
    """Build one wire hand object from arrays in the source's axes and joint order (26 or 25 rows)."""
    if not tracked or positions is None:
        return {"hand": hand, "tracked": False}
    n = len(positions)
    quats = np.tile(_IDENTITY, (n, 1)) if quats is None else quats
    radii = np.full(n, 0.01) if radii is None else radii
    valid = np.ones(n, dtype=bool) if valid is None else valid
    joints = [
        [round(float(v), decimals) for v in (*positions[i], *quats[i], radii[i])] if valid[i] else None
        for i in range(n)
    ]
    return {"hand": hand, "tracked": True, "confidence": round(float(confidence), 4), "joints": joints}


def encode_frame(t: float, hands: list[dict], source: str = "openxr", frame_id: str | None = None) -> str:
    """Serialise a wire frame (compact JSON, one line)."""
    obj: dict[str, Any] = {"v": WIRE_VERSION, "t": round(float(t), 6), "source": source}
    if frame_id is not None:
        obj["frame"] = frame_id
    obj["hands"] = hands
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


__all__ = [
    "DEFAULT_LIMITS",
    "NUM_WEBXR_JOINTS",
    "OPENXR_JOINTS",
    "PALM",
    "CaptureFrame",
    "HandFrame",
    "WireLimits",
    "decode_json",
    "encode_frame",
    "hand_to_wire",
    "lost_hand",
    "parse_frame",
]
