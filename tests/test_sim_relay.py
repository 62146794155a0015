"""The bridge relays the live mirror's state back to the headset page (issue 31): SimRelay's rules,
then a real quest_bridge fed by a real publisher process, read by WebSocket pages."""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import pytest
from apr_capture.sim_relay import NUM_ARM_JOINTS, NUM_KEYS, SimRelay
from capture_helpers import start_bridge, wait_for_line, ws_request, ws_url
from websockets.sync.client import connect

VIEW = json.dumps({"type": "sim_view", "version": 1, "placement": None, "model": {"bodies": [], "boxes": []}})


def _frame(relay: SimRelay, value: float) -> None:
    for side in ("left", "right"):
        relay.set_hand(side, 1.0, [value] * NUM_ARM_JOINTS)
    relay.set_keys(1.0, [value] * NUM_KEYS)


def test_a_page_gets_the_view_and_only_the_newest_frame():
    relay = SimRelay()
    page = relay.cursor()
    assert relay.pending(page) == []  # nothing from the mirror yet
    assert relay.set_view(VIEW)
    for v in (0.1, 0.2, 0.3):  # three frames while the page was busy
        _frame(relay, v)
    out = [json.loads(m) for m in relay.pending(page)]
    assert [m["type"] for m in out] == ["sim_view", "sim"]
    assert out[1]["left"] == [0.3] * NUM_ARM_JOINTS and out[1]["keys"] == [0.3] * NUM_KEYS
    assert relay.pending(page) == []  # nothing new: nothing sent
    late = relay.cursor()  # a page that connects later still gets the view and the current frame
    assert [json.loads(m)["type"] for m in relay.pending(late)] == ["sim_view", "sim"]


def test_notes_are_kept_in_order_and_a_page_that_falls_behind_is_told_what_it_missed():
    relay = SimRelay(max_notes=4)
    page = relay.cursor()
    for k in range(3):
        relay.add_notes(0.1 * k, [60 + k], [90])
    got = json.loads(relay.pending(page)[0])
    assert [n[1] for n in got["notes"]] == [[[60, 90]], [[61, 90]], [[62, 90]]] and got["missed"] == 0
    for k in range(7):  # more than the ring holds before the page reads again
        relay.add_notes(1.0 + k, [70 + k], [0])
    got = json.loads(relay.pending(page)[0])
    assert got["missed"] == 3 and [n[1][0][0] for n in got["notes"]] == [73, 74, 75, 76]
    assert relay.add_notes(2.0, [], [])  # a tick without events sends nothing
    assert relay.pending(page) == []


@pytest.mark.parametrize(
    ("call", "kind"),
    [
        (lambda r: r.set_view("{not json"), "view"),
        (lambda r: r.set_view(json.dumps({"type": "sim_view", "version": 99})), "view"),
        (lambda r: r.set_view(json.dumps([1, 2])), "view"),
        (lambda r: r.set_view("x" * (2 << 20)), "view"),
        (lambda r: r.set_hand("left", 1.0, [0.0] * 5), "hand"),
        (lambda r: r.set_hand("middle", 1.0, [0.0] * NUM_ARM_JOINTS), "hand"),
        (lambda r: r.set_hand("left", 1.0, [math.nan] * NUM_ARM_JOINTS), "hand"),
        (lambda r: r.set_keys(1.0, [0.0] * 87), "keys"),
        (lambda r: r.add_notes(1.0, [60, 61], [90]), "notes"),
        (lambda r: r.add_notes(1.0, [300], [90]), "notes"),
        (lambda r: r.add_notes(1.0, [math.inf], [90]), "notes"),
    ],
)
def test_malformed_mirror_messages_are_refused_and_the_last_good_state_stays(call, kind):
    relay = SimRelay()
    relay.set_view(VIEW)
    _frame(relay, 0.5)
    page = relay.cursor()
    relay.pending(page)
    assert call(relay) is False
    assert relay.refused == {kind: 1} and kind in relay.last_refusal
    assert relay.pending(page) == []  # nothing half-applied reaches the page
    _frame(relay, 0.6)
    assert json.loads(relay.pending(page)[-1])["left"][0] == 0.6


def test_the_retargeted_hands_reach_only_pages_that_asked_and_bad_ones_are_refused():
    relay = SimRelay()
    relay.set_hand_view('{"type":"hand_view"}')
    plain, overlay = relay.cursor(), relay.cursor()
    overlay.overlay = True
    flags = [0.0] * 24
    flags[4] = -1.0
    assert relay.set_retarget("left", 2.0, [0.1] * 24, flags)
    assert relay.set_retarget("left", 3.0, [0.2] * 24, [])  # no flags: none at a limit
    assert relay.pending(plain) == []  # a page that did not ask gets none of it
    view, frame = relay.pending(overlay)
    assert json.loads(view)["type"] == "hand_view"
    got = json.loads(frame)
    assert got["type"] == "retarget" and got["stamp"] == 3.0 and got["right"] is None
    assert got["left"] == {"q": [0.2] * 24, "limits": [0] * 24}  # the newest only
    assert relay.pending(overlay) == []
    for bad in (
        lambda: relay.set_retarget("left", 4.0, [0.1] * 23, []),
        lambda: relay.set_retarget("left", 4.0, [math.nan] * 24, []),
        lambda: relay.set_retarget("left", 4.0, [0.1] * 24, [2.0] * 24),
        lambda: relay.set_retarget("middle", 4.0, [0.1] * 24, []),
    ):
        assert bad() is False
    assert relay.refused == {"retarget": 4} and relay.pending(overlay) == []


FAKE_MIRROR = str(Path(__file__).with_name("fake_mirror.py"))


HOSTILE_VIEW = r"""
import sys, time
import rclpy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String
from apr_hand.qos import LATCHED_QOS
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node("hostile_view", namespace=sys.argv[1])
pub = node.create_publisher(String, "mirror/view", LATCHED_QOS)
while pub.get_subscription_count() == 0:
    time.sleep(0.01)
msg = String()
msg.data = '{"type": "sim_view", "version": 1, "model": '  # cut short
pub.publish(msg)
print("SENT", flush=True)
time.sleep(30)  # latched: stays until the test stops it
"""


def test_the_bridge_relays_the_mirror_to_a_page_and_a_stalled_page_holds_nothing_up(spawn):
    bridge, port, _, token = start_bridge(spawn, "sim_rate:=30.0")
    ns = bridge.topics[0].rsplit("/", 3)[0]  # /tNNN/hands/left/skeleton: the relay listens in /tNNN
    mirror = spawn([sys.executable, FAKE_MIRROR, ns, "counting", "50"])
    with connect(ws_url(port, token), open_timeout=10) as page, connect(ws_url(port, token)) as stalled:
        stalled.send(json.dumps({"type": "sim_subscribe"}))  # subscribes, then never reads
        page.send(json.dumps({"type": "sim_subscribe"}))
        wait_for_line(mirror, "PUBLISHING", timeout=30)
        got: dict[str, list] = {"sim_view": [], "sim": [], "notes": []}
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(got["notes"]) < 8:
            m = json.loads(page.recv(timeout=20))
            if m.get("type") in got:
                got[m["type"]].append(m)
        assert got["sim_view"] and got["sim_view"][0]["version"] == 1
        frames = got["sim"]
        assert len(frames) >= 10 and all(len(f["left"]) == 27 and len(f["keys"]) == 88 for f in frames)
        stamps = [f["stamp"] for f in frames]
        assert stamps == sorted(stamps)  # newest only, never an older frame after a newer one
        assert all(not any(math.isnan(v) for v in f["left"]) for f in frames)
        events = [e for m in got["notes"] for _, batch in m["notes"] for e in batch]
        assert len(events) >= 8 and all(e[1] == 100 for e in events)
        spawn([sys.executable, "-c", HOSTILE_VIEW, ns])  # a broken view while the page watches
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            status = ws_request(page, "status")
            if status["sim_refused"].get("view"):
                break
            time.sleep(0.1)
        assert status["sim_refused"] == {"view": 1, "hand": 1}, status  # the broken view and the NaN
        assert status["sim_pages"] == 2  # the stalled page is still connected, and nothing waited on it
        more = [json.loads(page.recv(timeout=20)) for _ in range(5)]  # frames still flow, the view held
        assert all(m["type"] in ("sim", "notes") for m in more)
        with connect(ws_url(port, token)) as brief:  # a page that subscribes and goes away
            brief.send(json.dumps({"type": "sim_subscribe"}))
            kinds = {json.loads(brief.recv(timeout=20))["type"] for _ in range(3)}  # hello, then the sim
            assert kinds & {"sim_view", "sim", "notes"}, kinds
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and ws_request(page, "status")["sim_pages"] != 2:
            time.sleep(0.1)
        assert ws_request(page, "status")["sim_pages"] == 2  # its sender ended with it
        assert json.loads(page.recv(timeout=20))["type"] in ("sim", "notes")  # and the others go on
