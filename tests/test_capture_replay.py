"""capture_replay plays JSON lines and bags into the skeleton topics at the original rate, and
demo_capture records a bag through the bridge's UDP input path."""

from __future__ import annotations

import json
import sys

import numpy as np
from apr_capture.bag_types import HAND_SKELETON, typestore
from apr_capture.capture_replay import load_capture, skeleton_to_wire
from apr_capture.demo_capture import REFERENCE_BAG, REFERENCE_DURATION_S, record_demo_bag
from apr_capture.synthetic_capture import write_capture
from apr_capture.wire import parse_frame
from capture_helpers import hand_topics, read_dump, subscriber_cmd, unique_prefix, wait_for_line
from rosbags.highlevel import AnyReader

# Messages per hand in the bundled bag: 30 Hz frames plus one tracking-loss message.
BUNDLED_PER_HAND = round(REFERENCE_DURATION_S * 30) + 1


def _replay(spawn, tmp_path, capture, count: int, *args: str, idle: float = 1.5) -> list[dict]:
    dump = tmp_path / "got.jsonl"
    prefix = unique_prefix()
    sub = spawn(subscriber_cmd(dump, count, timeout=30, topics=hand_topics(prefix), idle=idle))
    cmd = [
        sys.executable,
        "-m",
        "apr_capture.capture_replay",
        "--input",
        str(capture),
        "--topic-prefix",
        prefix,
    ]
    spawn(cmd + list(args))
    wait_for_line(sub, "DONE", timeout=40)
    return read_dump(dump)


def test_jsonl_replay_at_original_rate(spawn, tmp_path):
    capture = write_capture(tmp_path / "c.jsonl", seed=4, duration_s=1.0)
    frames = [parse_frame(line) for line in capture.read_text().splitlines()[1:]]
    got = _replay(spawn, tmp_path, capture, 2 * len(frames), "--wait-subscribers-s", "10", idle=1.5)
    for side in (0, 1):
        msgs = [g for g in got if g["handedness"] == side]
        # Best effort: a message sent before the subscriber side finished matching may be lost.
        assert len(frames) == 30 and 28 <= len(msgs) <= 30
        stamps = np.array([m["stamp_ns"] for m in msgs]) * 1e-9
        # tol[any-x86]: stamps are the schedule (start + Δt), in ns: 1e-4 s ≫ their rounding
        np.testing.assert_allclose(np.diff(stamps), 1 / 30, atol=1e-4)  # original spacing, re-timed
        arrival = np.array([m["recv_ns"] for m in msgs]) * 1e-9
        # Paced, not as fast as possible (~1 ms): a busy machine only delays arrivals, so no upper bound.
        assert arrival[-1] - arrival[0] > 0.5
        # What arrived is the capture's tail, frame for frame, exactly.
        for f, m in zip(frames[len(frames) - len(msgs) :], msgs, strict=True):
            np.testing.assert_array_equal(m["positions"], f.hands[side].positions)


def test_bag_replay(spawn, tmp_path):
    got = _replay(spawn, tmp_path, REFERENCE_BAG, 2 * BUNDLED_PER_HAND, "--speed", "4")
    with AnyReader([REFERENCE_BAG], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.msgtype == HAND_SKELETON]
        ref = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]
    ref_left = [m for m in ref if m.handedness == 0]
    got_left = [g for g in got if g["handedness"] == 0]
    assert len(ref_left) == BUNDLED_PER_HAND
    assert BUNDLED_PER_HAND - 2 <= len(got_left) <= BUNDLED_PER_HAND  # best effort: see above
    ref_left = ref_left[len(ref_left) - len(got_left) :]
    for m, g in zip(ref_left, got_left, strict=True):
        assert g["tracked"] == m.tracked and g["valid"] == list(m.valid)
        pos = [[p.position.x, p.position.y, p.position.z] for p in m.poses]
        np.testing.assert_allclose(g["positions"], pos, atol=1e-9)  # tol[any-x86]: 9-decimal wire rounding
    span = (got_left[-1]["stamp_ns"] - got_left[0]["stamp_ns"]) * 1e-9
    ref_span = (ref_left[-1].header.stamp.sec - ref_left[0].header.stamp.sec) + (
        ref_left[-1].header.stamp.nanosec - ref_left[0].header.stamp.nanosec
    ) * 1e-9
    # tol[any-x86]: stamps come from the schedule (Δt / speed), not from arrival times
    np.testing.assert_allclose(span, ref_span / 4, rtol=0.02)


def test_skeleton_to_wire_inverts_the_bridge():
    frames = load_capture(REFERENCE_BAG)
    with AnyReader([REFERENCE_BAG], default_typestore=typestore()) as reader:
        conn = next(c for c in reader.connections if c.msgtype == HAND_SKELETON)
        _, _, raw = next(iter(reader.messages(connections=[conn])))
        msg = reader.deserialize(raw, conn.msgtype)
    t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
    hand = parse_frame(json.dumps(skeleton_to_wire(msg, t))).hands[0]
    np.testing.assert_allclose(  # tol[any-x86]: rtol 1e-7 ≫ the 9-decimal wire rounding of O(1) m
        hand.positions, [[p.position.x, p.position.y, p.position.z] for p in msg.poses]
    )
    quat = [[p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w] for p in msg.poses]
    # tol[any-x86]: unit quaternions through 9-decimal wire rounding: |q·q'| − 1 ~ 1e-18 ≪ 1e-9
    np.testing.assert_allclose(np.abs(np.sum(hand.orientations * np.array(quat), 1)), 1.0, atol=1e-9)
    assert len(frames) == 2 * BUNDLED_PER_HAND


def test_demo_bag(tmp_path):
    prefix = unique_prefix()
    bag = record_demo_bag(tmp_path / "demo", speed=4.0, topic_prefix=prefix)
    assert bag.is_dir() and bag.parent == tmp_path / "demo"
    meta = (bag / "metadata.yaml").read_text()
    assert '\\"synthetic\\": true' in meta or '"synthetic": true' in meta
    with AnyReader([bag], default_typestore=typestore()) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    left, right = hand_topics(prefix)
    # every frame and the loss message: both sides of discovery matched before the first frame was sent
    assert all(counts[t] == BUNDLED_PER_HAND for t in (left, right)), counts
    assert counts["/apr/capture/metadata"] == 1
