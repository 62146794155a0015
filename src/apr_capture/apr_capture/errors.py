"""Typed errors of the capture wire format and tools: each names the problem and the fix."""

from __future__ import annotations


class WireFormatError(ValueError):
    """A capture frame was rejected. ``kind`` is a short stable label used for drop counters."""

    kind = "invalid"


class MalformedFrameError(WireFormatError):
    """Not JSON, or JSON without the documented structure (see docs/capture.md)."""

    kind = "malformed"


class OversizedFrameError(WireFormatError):
    """A frame larger than the bridge's ``max_frame_bytes``."""

    kind = "oversized"


class JointCountError(WireFormatError):
    """A tracked hand with neither 26 (full) nor 25 (WebXR, no palm) joints."""

    kind = "joint_count"


class NonFiniteValueError(WireFormatError):
    """NaN or Inf anywhere in a frame."""

    kind = "non_finite"


class AbsurdValueError(WireFormatError):
    """Finite but physically impossible values (positions far away, zero quaternions, huge radii)."""

    kind = "absurd"


class TimestampError(WireFormatError):
    """A capture time that is missing, non-monotonic, too far in the future, or too old."""

    kind = "timestamp"


class RateLimitedError(WireFormatError):
    """More frames than the bridge's ``max_rate`` allows (a flood)."""

    kind = "rate_limited"


class RecorderError(RuntimeError):
    """The reference recorder cannot write the bag (exists, unwritable, disk full, bad topic)."""


class ReplayError(RuntimeError):
    """A capture file or bag cannot be replayed (missing, unknown format, no skeleton topics)."""


class BagRepairError(RuntimeError):
    """A bag cannot be repaired (no storage file, nothing decodable, output exists/unwritable)."""
