"""Bridge core (no ROS): rate limiting, timestamps, tracking loss, token, drop counting."""

from __future__ import annotations

import pytest
from apr_capture.bridge_core import BridgeConfig, BridgeCore, UnauthorizedError, control_message
from apr_capture.errors import MalformedFrameError, RateLimitedError, TimestampError
from apr_capture.wire import encode_frame, hand_to_wire
from apr_hand.rate_limit import DropCounter, TokenBucket
from capture_helpers import xr_hand

NOW = 1_700_000_000.0


def _frame(t: float, sides=("left", "right"), token: str | None = None) -> str:
    text = encode_frame(t, [hand_to_wire(s, *xr_hand(s)) for s in sides])
    return text if token is None else text[:-1] + f',"token":"{token}"}}'


def test_token_bucket_rate_and_burst():
    b = TokenBucket(rate=10.0, burst=3)
    assert [b.allow(0.0) for _ in range(4)] == [True, True, True, False]
    assert b.allow(0.1) and not b.allow(0.1)  # one token per 0.1 s
    with pytest.raises(ValueError):
        TokenBucket(rate=0, burst=1)


def test_drop_counter_rate_limits_warnings():
    d = DropCounter(interval=2.0)
    assert d.drop("nan", 0.0) == 1
    assert d.drop("nan", 0.5) is None and d.drop("nan", 1.0) is None
    assert d.drop("nan", 2.5) == 3 and d.counts["nan"] == 4  # the warning reports the suppressed ones


def test_timestamps_monotonic_future_old():
    core = BridgeCore(BridgeConfig(max_rate=1000))
    out = core.ingest(_frame(NOW), "a", NOW, need_token=False)
    assert [a.stamp for a in out] == [NOW, NOW]
    with pytest.raises(TimestampError, match="not after"):
        core.ingest(_frame(NOW), "a", NOW, need_token=False)
    with pytest.raises(TimestampError, match="future"):
        core.ingest(_frame(NOW + 2), "a", NOW, need_token=False)
    with pytest.raises(TimestampError, match="old"):
        core.ingest(_frame(NOW - 60), "a", NOW, need_token=False)
    # receive mode stamps with the arrival time and skips the clock checks, keeping the order check
    recv = BridgeCore(BridgeConfig(time_source="receive"))
    assert recv.ingest(_frame(5.0), "a", NOW, False)[0].stamp == NOW
    with pytest.raises(ValueError):
        BridgeConfig(time_source="gps")


def test_tracking_loss_published_once():
    core = BridgeCore(BridgeConfig(tracking_timeout_s=0.3))
    core.ingest(_frame(NOW, ("left",)), "a", NOW, False)
    assert core.expire(NOW + 0.2) == []
    lost = core.expire(NOW + 0.5)
    assert len(lost) == 1 and not lost[0].hand.tracked and not lost[0].hand.valid.any()
    assert lost[0].hand.is_consistent() and core.expire(NOW + 1.0) == []


def test_flood_and_token():
    core = BridgeCore(BridgeConfig(max_rate=20), token="s3cret")
    with pytest.raises(UnauthorizedError):
        core.ingest(_frame(NOW), "u", NOW, need_token=True)
    with pytest.raises(UnauthorizedError):
        core.ingest(_frame(NOW, token="wrong"), "u", NOW, need_token=True)
    ok = 0
    for k in range(40):
        try:
            core.ingest(_frame(NOW + k * 1e-3, token="s3cret"), "u", NOW + k * 1e-3, need_token=True)
            ok += 1
        except RateLimitedError:
            pass
    assert 3 <= ok <= 4  # burst max(4, rate/4) = 5, minus the 2 unauthorised tries, then dry


def test_control_messages():
    assert control_message({"type": "sync"}) == "sync" and control_message({"t": 1}) is None
    with pytest.raises(MalformedFrameError):
        control_message({"type": "shutdown"})
