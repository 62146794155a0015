"""The bridge's ROS-free core: authenticate, rate-limit, parse, time-check and track hands.

``quest_bridge`` feeds it every WebSocket/UDP payload and publishes what comes out; all the
decisions (what is dropped and why, when a hand counts as lost) live here so they are unit-testable.
"""

from __future__ import annotations

import hmac
from dataclasses import dataclass, field

from apr_hand.rate_limit import DropCounter, TokenBucket

from .errors import MalformedFrameError, RateLimitedError, TimestampError, WireFormatError
from .wire import DEFAULT_LIMITS, HandFrame, WireLimits, decode_json, lost_hand, parse_frame

TIME_SOURCES = ("capture", "receive")


class UnauthorizedError(WireFormatError):
    """A UDP frame without the pairing token (see the bridge's ``token`` parameter)."""

    kind = "unauthorized"


@dataclass
class BridgeConfig:
    """Bridge behaviour (the node's ROS parameters of the same names)."""

    max_rate: float = 120.0
    """Frames per second accepted per sender (bursts of max_rate/4); more is a flood."""
    max_future_s: float = 0.5
    """Reject capture times further than this ahead of the bridge clock."""
    max_age_s: float = 5.0
    """Reject capture times older than this (clock not synced, or stale queued frames)."""
    tracking_timeout_s: float = 0.3
    """A hand with no frame for this long is published as lost (tracked=false)."""
    time_source: str = "capture"
    """'capture': stamp = the frame's t; 'receive': stamp = arrival time (t only ordered)."""
    limits: WireLimits = DEFAULT_LIMITS

    def __post_init__(self) -> None:
        if self.time_source not in TIME_SOURCES:
            raise ValueError(f"time_source must be one of {TIME_SOURCES}, got {self.time_source!r}")


@dataclass
class Accepted:
    """One hand to publish with its stamp (seconds, bridge clock) and frame id (None = default)."""

    hand: HandFrame
    stamp: float
    frame_id: str | None


@dataclass
class BridgeCore:
    """Stateful frame gate. ``now`` arguments are bridge wall-clock seconds (time.time())."""

    config: BridgeConfig = field(default_factory=BridgeConfig)
    token: str | None = None
    drops: DropCounter = field(default_factory=DropCounter)
    accepted: int = 0
    _buckets: dict[object, TokenBucket] = field(default_factory=dict)
    _global: TokenBucket | None = None
    _last_t: dict[int, float] = field(default_factory=dict)
    _last_seen: dict[int, float] = field(default_factory=dict)

    def _bucket(self, sender: object) -> TokenBucket:
        if sender not in self._buckets:
            if len(self._buckets) > 256:  # many spoofed UDP senders: forget idle ones
                self._buckets.clear()
            self._buckets[sender] = TokenBucket(self.config.max_rate, max(4.0, self.config.max_rate / 4))
        return self._buckets[sender]

    def ingest(
        self, data: bytes | str | dict, sender: object, now: float, need_token: bool
    ) -> list[Accepted]:
        """Gate and parse one payload. Raises a WireFormatError subclass when it is dropped."""
        if self._global is None:
            self._global = TokenBucket(4 * self.config.max_rate, max(8.0, self.config.max_rate))
        if not self._bucket(sender).allow(now) or not self._global.allow(now):
            raise RateLimitedError(f"sender {sender} exceeds max_rate={self.config.max_rate} frames/s")
        obj = data if isinstance(data, dict) else decode_json(data, self.config.limits)
        if need_token:
            tok = obj.get("token")
            if not isinstance(tok, str) or self.token is None or not hmac.compare_digest(tok, self.token):
                raise UnauthorizedError(f"frame from {sender} lacks the pairing token (field 'token')")
        frame = parse_frame(obj, self.config.limits)
        t = frame.t
        if self.config.time_source == "capture":
            if t > now + self.config.max_future_s:
                raise TimestampError(
                    f"t={t:.3f} is {t - now:.3f} s in the future; sync the sender's clock "
                    "or run the bridge with time_source:=receive"
                )
            if t < now - self.config.max_age_s:
                raise TimestampError(
                    f"t={t:.3f} is {now - t:.1f} s old (max_age_s={self.config.max_age_s}); "
                    "sync the sender's clock or use time_source:=receive"
                )
        for hand in frame.hands:
            last = self._last_t.get(hand.handedness)
            if last is not None and t <= last:
                raise TimestampError(f"t={t:.6f} is not after the previous frame's t={last:.6f}")
        stamp = t if self.config.time_source == "capture" else now
        out = []
        for hand in frame.hands:
            self._last_t[hand.handedness] = t
            if hand.tracked:
                self._last_seen[hand.handedness] = now
            else:
                self._last_seen.pop(hand.handedness, None)
            out.append(Accepted(hand, stamp, frame.frame_id))
        self.accepted += 1
        return out

    def expire(self, now: float) -> list[Accepted]:
        """Hands tracked before but silent for tracking_timeout_s: publish them as lost, once."""
        out = []
        for side, seen in list(self._last_seen.items()):
            if now - seen > self.config.tracking_timeout_s:
                del self._last_seen[side]
                out.append(Accepted(lost_hand(side), now, None))
        return out

    def reset_sender(self, sender: object) -> None:
        """Forget a disconnected sender's rate bucket."""
        self._buckets.pop(sender, None)


def control_message(obj: dict) -> str | None:
    """The ``type`` of a WebSocket control message ('sync', 'status', 'sim_subscribe': the page
    asks for the live mirror's state, ``sim_relay``; 'overlay_subscribe': for the retargeted hands
    too), None for a frame."""
    kind = obj.get("type", "frame")
    if kind == "frame":
        return None
    if kind not in ("sync", "status", "sim_subscribe", "overlay_subscribe"):
        raise MalformedFrameError(f"unknown message type {str(kind)[:20]!r}")
    return kind
