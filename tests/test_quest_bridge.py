"""quest_bridge end to end: WebSocket and UDP clients feed the bridge process, a subscriber process
receives exactly what was sent; bad input is dropped and counted; tokens and HTTPS are enforced."""

from __future__ import annotations

import json
import socket
import ssl
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
from apr_capture.wire import encode_frame, hand_to_wire, parse_frame
from capture_helpers import (
    read_dump,
    start_bridge,
    subscriber_cmd,
    wait_for_line,
    wait_subscribed,
    warm_up,
    ws_request,
    ws_url,
    xr_hand,
)
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect


def _frame(t: float, k: int, n: int, source: str, token: str | None = None) -> str:
    hands = [hand_to_wire(s, *xr_hand(s, 0.1 * k, n)) for s in ("left", "right")]
    if k % 5 == 3:  # a joint the tracker lost: sent as null, must arrive invalid
        hands[0]["joints"][7] = None
    text = encode_frame(t, hands, source=source)
    return text if token is None else text[:-1] + f',"token":"{token}"}}'


def test_ws_and_udp_frames_arrive_exactly(spawn, tmp_path):
    proc, port, udp_port, token = start_bridge(spawn)
    n_ws, n_udp = 12, 12
    dump = tmp_path / "got.jsonl"
    sub = spawn(subscriber_cmd(dump, 10_000, topics=proc.topics, idle=1.0))
    wait_for_line(sub, "READY")
    sent: list[str] = []
    with connect(ws_url(port, token)) as ws:
        wait_subscribed(ws)
        needles = [(sub, f"FIRST {t}") for t in proc.topics]
        t_real = warm_up(lambda: ws.send(_frame(time.time(), 99, 25, "webxr")), needles)
        for k in range(n_ws):  # WebXR page format: 25 joints, palm synthesised by the bridge
            sent.append(_frame(time.time(), k, 25, "webxr"))
            ws.send(sent[-1])
            time.sleep(0.01)
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for k in range(n_udp):  # native app format: 26 OpenXR joints
            sent.append(_frame(time.time(), k, 26, "openxr", token))
            udp.sendto(sent[-1].encode(), ("127.0.0.1", udp_port))
            time.sleep(0.01)
        wait_for_line(sub, "DONE", timeout=20)
        status = ws_request(ws, "status")
    assert status["dropped"] == {}
    got = [g for g in read_dump(dump) if g["stamp_ns"] > t_real * 1e9]
    for side, topic in enumerate(proc.topics):
        msgs = [g for g in got if g["topic"] == topic]
        assert len(msgs) == n_ws + n_udp + 1, f"{topic}: {len(msgs)} messages"
        for text, msg in zip(sent, msgs, strict=False):
            want = parse_frame(text)
            hand = want.hands[side]
            assert msg["stamp_ns"] == round(want.t * 1e9)
            assert msg["handedness"] == side and msg["tracked"] and msg["frame_id"] == "quest_local"
            assert msg["valid"] == hand.valid.tolist()
            np.testing.assert_array_equal(msg["positions"], hand.positions)
            np.testing.assert_array_equal(msg["orientations"], hand.orientations)
            np.testing.assert_array_equal(np.float32(msg["radii"]), hand.radii)
        assert not msgs[3]["valid"][8] if side == 0 else all(msgs[3]["valid"])
        # Then the stream stopped: tracking loss is published, with no pose data at all.
        lost = msgs[-1]
        assert not lost["tracked"] and not any(lost["valid"]) and not np.any(lost["positions"])


def test_bad_input_is_dropped_and_counted(spawn, tmp_path):
    proc, port, udp_port, token = start_bridge(spawn, "max_rate:=50.0")
    dump = tmp_path / "got.jsonl"
    sub = spawn(subscriber_cmd(dump, 10_000, timeout=3.0, topics=proc.topics))
    wait_for_line(sub, "READY")
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send(text: str) -> None:
        udp.sendto(text.encode(), ("127.0.0.1", udp_port))
        time.sleep(0.025)  # stay under max_rate so only the flood below is rate limited

    with connect(ws_url(port, token)) as ws:
        wait_subscribed(ws)
        now = time.time()
        good = _frame(now, 0, 26, "openxr", token)
        send(good)
        send("{definitely not json")  # malformed
        send(good.replace('"joints":[[', '"joints":[[NaN,', 1))  # non-finite
        send(_frame(now + 0.01, 1, 24, "openxr", token))  # joint count
        send(_frame(now + 60.0, 2, 26, "openxr", token))  # future
        send(_frame(now - 1.0, 3, 26, "openxr", token))  # non-monotonic
        send(_frame(now + 0.02, 4, 26, "openxr", None))  # no token
        far = json.loads(_frame(now + 0.03, 6, 26, "openxr", token))
        far["hands"][0]["joints"][4][1] = 90000.0
        send(json.dumps(far))  # absurd
        ws.send(_frame(now + 0.04, 5, 25, "webxr")[:-1] + ',"pad":"' + "x" * 70_000 + '"}')  # oversized
        time.sleep(0.1)
        t_flood = time.monotonic()
        stamp0 = time.time()  # stamped as sent: each frame passes the clock checks, whatever the delay
        flood = [_frame(stamp0 + k * 1e-4, k, 26, "openxr", token).encode() for k in range(300)]
        deadline = time.monotonic() + 120  # catches a hang only

        def counted_up_to(n: int) -> dict:
            """Until the bridge has counted (accepted or dropped) n frames; its status then."""
            while True:
                status = ws_request(ws, "status")
                if sum(status["dropped"].values()) + status["accepted"] >= n:
                    return status
                assert time.monotonic() < deadline, f"the bridge did not count {n} frames: {status}"
                time.sleep(0.002)

        # Far above max_rate, in windows of 10 the bridge has counted before the next: the kernel's
        # UDP buffer never overflows, however slowly a busy machine runs the bridge.
        for k in range(0, len(flood), 10):
            for data in flood[k : k + 10]:
                udp.sendto(data, ("127.0.0.1", udp_port))
            status = counted_up_to(9 + k + len(flood[k : k + 10]))
        # An upper bound on how long the bridge's bucket refilled while the flood came in: from the
        # first frame sent to the status that counted the last (a slow machine makes it longer).
        t_flood = time.monotonic() - t_flood
    dropped = status["dropped"]
    for kind in (
        "malformed",
        "non_finite",
        "joint_count",
        "timestamp",
        "unauthorized",
        "absurd",
        "oversized",
    ):
        assert dropped.get(kind, 0) >= 1, (kind, dropped)
    assert dropped["timestamp"] == 2
    # Token bucket, counted on what was sent: of the 300 flood frames, each was either accepted or rate
    # limited, and at most the burst (12.5) + 50 frames/s over the flood's span got through.
    flood_accepted = status["accepted"] - 1  # the one good frame before the flood
    assert flood_accepted + dropped.get("rate_limited", 0) == 300, status
    assert 0 <= flood_accepted <= 13 + 50 * t_flood, (status, t_flood)
    assert proc.poll() is None, "bridge crashed"
    wait_for_line(sub, "DONE", timeout=15)
    for msg in read_dump(dump):  # only consistent skeletons were published
        assert msg["tracked"] == any(msg["valid"])
        assert np.isfinite(msg["positions"]).all() and np.abs(msg["positions"]).max() < 10


def test_token_and_https(spawn, tmp_path):
    cert_dir = tmp_path / "tls"
    proc, port, _, token = start_bridge(spawn, "https:=true", f"cert_dir:={cert_dir}")
    assert (cert_dir / "cert.pem").is_file() and (cert_dir / "key.pem").is_file()
    ctx = ssl.create_default_context(cafile=str(cert_dir / "cert.pem"))
    with urllib.request.urlopen(f"https://localhost:{port}/?token={token}", context=ctx, timeout=5) as page:
        html = page.read().decode()
        assert page.status == 200 and f"hands.js?token={token}" in html
    with urllib.request.urlopen(f"https://localhost:{port}/hands.js?token={token}", context=ctx) as resp:
        js = resp.read()
    assert b"hand-tracking" in js
    for url in (f"https://localhost:{port}/", f"https://localhost:{port}/?token=wrong"):
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(url, context=ctx, timeout=5)
        assert err.value.code == 403
        err.value.close()
    with pytest.raises(InvalidStatus) as refused:
        connect(ws_url(port, None, "wss").replace("127.0.0.1", "localhost"), ssl=ctx)
    assert refused.value.response.status_code == 403
    with connect(ws_url(port, token, "wss").replace("127.0.0.1", "localhost"), ssl=ctx) as ws:
        hello = json.loads(ws.recv(timeout=5))
        assert hello["type"] == "hello"
        sync = ws_request(ws, "sync", t0=1.0)
        assert sync["t0"] == 1.0 and abs(sync["t1"] - time.time()) < 5
