"""apr_hand.skeleton_cdr reads a HandSkeleton from its bytes exactly as rclpy deserializes it."""

from __future__ import annotations

import sys
import textwrap
import time

import numpy as np
import pytest
from apr_hand.skeleton_cdr import SkeletonDecodeError, decode_skeleton
from rclpy.serialization import serialize_message

from apr_msgs.msg import HandSkeleton


def _message(rng: np.random.Generator, frame_id: str) -> HandSkeleton:
    m = HandSkeleton()
    m.header.stamp.sec, m.header.stamp.nanosec = int(rng.integers(0, 2**31)), int(rng.integers(0, 10**9))
    m.header.frame_id = frame_id
    m.handedness, m.tracked, m.confidence = (
        int(rng.integers(0, 2)),
        bool(rng.integers(0, 2)),
        float(rng.random()),
    )
    for p, x in zip(m.poses, rng.normal(size=(26, 7)), strict=True):
        p.position.x, p.position.y, p.position.z = (float(v) for v in x[:3])
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (float(v) for v in x[3:])
    m.radii = rng.random(26).astype(np.float32)
    m.valid = [bool(v) for v in rng.integers(0, 2, 26)]
    return m


# every frame_id length modulo 8 moves the fields' alignment padding: all of them, and non-ASCII
@pytest.mark.parametrize(
    "frame_id", ["", "a", "ab", "abc", "quest", "quest_l", "quest_local", "tracking_frame", "é"]
)
def test_decode_equals_the_message_rclpy_serialized(frame_id):
    rng = np.random.default_rng(len(frame_id))
    for _ in range(5):
        m = _message(rng, frame_id)
        f = decode_skeleton(serialize_message(m))
        assert f.stamp_ns == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        assert f.frame_id == frame_id and f.handedness == m.handedness and f.tracked == m.tracked
        assert f.confidence == np.float32(m.confidence)
        pos = [(p.position.x, p.position.y, p.position.z) for p in m.poses]
        quat = [(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w) for p in m.poses]
        np.testing.assert_array_equal(f.positions, pos)  # the same float64 bits
        np.testing.assert_array_equal(f.orientations, quat)
        np.testing.assert_array_equal(f.radii, np.asarray(m.radii, np.float32))
        np.testing.assert_array_equal(f.valid, np.asarray(m.valid, bool))


def test_bytes_that_are_no_hand_skeleton_are_refused_by_name():
    good = serialize_message(_message(np.random.default_rng(0), "quest_local"))
    for bad, why in [
        (b"", "not a little-endian CDR"),
        (b"\x00\x00\x00\x00" + good[4:], "not a little-endian CDR"),  # big endian
        (good[:-1], "a HandSkeleton has"),  # truncated
        (good + b"\x00" * 4, "a HandSkeleton has"),  # more than the wire's padding
        (good[:12] + (10**6).to_bytes(4, "little") + good[16:], "frame_id of 1000000 bytes"),
    ]:
        with pytest.raises(SkeletonDecodeError, match=why):
            decode_skeleton(bad)


def test_what_a_publisher_process_sends_decodes_padding_and_all(spawn):
    """DDS pads a message to a multiple of 4 bytes on the wire: a raw subscription gets those too."""
    publisher = textwrap.dedent("""
        import time, rclpy
        from rclpy.qos import qos_profile_sensor_data
        from apr_msgs.msg import HandSkeleton
        rclpy.init()
        node = rclpy.create_node("cdr_pub")
        pub = node.create_publisher(HandSkeleton, "/cdr_test/skeleton", qos_profile_sensor_data)
        m = HandSkeleton()
        m.header.frame_id, m.header.stamp.sec, m.handedness, m.tracked = "quest_local", 7, 1, True
        m.poses[1].position.x = 0.25
        for _ in range(600):  # 30 s at most
            pub.publish(m)
            time.sleep(0.05)
    """)
    import rclpy
    from rclpy.qos import qos_profile_sensor_data

    spawn([sys.executable, "-c", publisher])
    rclpy.init()
    try:
        node = rclpy.create_node("cdr_sub")
        got: list[bytes] = []
        node.create_subscription(
            HandSkeleton, "/cdr_test/skeleton", got.append, qos_profile_sensor_data, raw=True
        )
        deadline = time.monotonic() + 30
        while not got and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert got, "no message from the publisher process"
    frame = decode_skeleton(got[0])
    assert frame.frame_id == "quest_local" and frame.stamp_ns == 7 * 10**9 and frame.handedness == 1
    assert frame.tracked and frame.positions[1, 0] == 0.25 and len(got[0]) % 4 == 0
