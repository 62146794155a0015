"""hand_mirror with ``pace:=input``, in process: the sim's clock is the inputs' capture clock.

Messages go straight into the node's callbacks (no middleware, no wall clock), so each check is a
statement about stamps: an input takes effect exactly when the clock reaches its stamp, the clock
never runs past the newest retargeted joint state, and staleness is counted in capture time.
"""

from __future__ import annotations

import numpy as np
import pytest
import rclpy
from apr_hand.openxr import WRIST
from apr_hand.spec import HAND_JOINTS, SIDES, prefixed
from apr_sim.serve.hand_mirror import HandMirror
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from apr_msgs.msg import HandSkeleton

T0_NS = 1_766_000_000_000_000_000  # a capture stamp (ns): only differences matter
FRAME_NS = 33_333_333  # 30 Hz capture


@pytest.fixture
def mirror():
    rclpy.init()
    node = HandMirror([Parameter("pace", value="input"), Parameter("audio", value="off")])
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _stamp(msg, ns: int):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
    return msg


def _joints(side: str, ns: int, angle: float = 0.1) -> JointState:
    names = prefixed(side, HAND_JOINTS)
    return _stamp(JointState(name=names, position=[angle] * len(names)), ns)


def _skeleton(side: str, ns: int, tracked: bool = True, y: float = 0.0) -> bytes:
    """A HandSkeleton as the mirror's raw subscription gets it: serialized."""
    msg = _stamp(HandSkeleton(), ns)
    msg.handedness = SIDES.index(side)
    msg.tracked = tracked
    msg.valid = [tracked] * 26
    wrist = msg.poses[WRIST].position
    wrist.x, wrist.y, wrist.z = 0.3, y, 1.0
    return serialize_message(msg)


def _frame(node: HandMirror, k: int, tracked: dict[str, bool] | None = None) -> None:
    """Capture frame k of both hands: skeletons first, then the retargeter's joint states."""
    ns = T0_NS + k * FRAME_NS
    for side in SIDES:
        ok = True if tracked is None else tracked[side]
        node._on_skeleton(side, _skeleton(side, ns, ok, y=0.2 if side == "left" else -0.2))
        if ok:
            node._on_joints(side, _joints(side, ns))


def _run(node: HandMirror) -> int:
    """Every tick the inputs allow; how many ran."""
    ticks = 0
    while node.input_tick_due():
        node.advance_clock()
        node.apply_inputs()
        ticks += 1
    return ticks


def test_the_clock_starts_at_the_first_stamp_and_stops_at_the_newest_joint_state(mirror):
    assert not mirror.input_tick_due()  # nothing received: the sim waits
    mirror._on_skeleton("left", _skeleton("left", T0_NS))
    assert mirror.clock_ns == T0_NS and not mirror.input_tick_due()  # skeletons alone never advance it
    assert mirror.counts["skeleton_frames"] == 0  # queued until the clock's first tick reaches it
    _frame(mirror, 0)
    _frame(mirror, 10)
    ticks = _run(mirror)
    dt_ns = round(mirror.dt * 1e9)
    assert ticks == (10 * FRAME_NS) // dt_ns  # up to the newest joint state, never past it
    assert mirror.clock_ns <= T0_NS + 10 * FRAME_NS < mirror.clock_ns + dt_ns


def test_each_input_applies_when_the_clock_reaches_its_stamp(mirror):
    for k in range(3):
        _frame(mirror, k)
    # The first tick takes frame 0 (stamped at the clock's start), and nothing newer.
    mirror.advance_clock()
    assert mirror.counts["skeleton_frames"] == 2 and mirror.counts["joint_frames"] == 2  # frame 0's
    while mirror.clock_ns < T0_NS + FRAME_NS:
        assert mirror.counts["joint_frames"] == 2  # frame 1 waits for its own stamp
        mirror.advance_clock()
    assert mirror.counts["joint_frames"] == 4 and mirror.joints["left"][1] == T0_NS + FRAME_NS


def test_staleness_and_calibration_are_counted_in_capture_time(mirror):
    """A hand whose frames stop for longer than stale_s (capture time) is held; both hands still for
    calibration_s (capture time) calibrate, however fast the frames were fed in."""
    n_still = int(np.ceil(float(mirror.p["calibration_s"]) * 1e9 / FRAME_NS)) + 2
    for k in range(n_still):
        _frame(mirror, k)
    _run(mirror)
    assert mirror.calibration is not None  # fed in an instant of wall time, still it took 0.5 s
    assert mirror.following == {"left": True, "right": True}
    stale_frames = int(np.ceil(float(mirror.p["stale_s"]) * 1e9 / FRAME_NS)) + 2
    for k in range(n_still, n_still + stale_frames):  # the right hand's tracking is lost
        _frame(mirror, k, tracked={"left": True, "right": False})
    _run(mirror)
    assert mirror.following == {"left": True, "right": False} and mirror.holds["right"] == 1
    assert mirror.holds["left"] == 0  # the left hand, fed the same way, was never stale


def test_without_joint_states_the_queue_stays_bounded(mirror, monkeypatch):
    """Skeletons alone (no retargeter) never move the clock; what waits for it is bounded."""
    import apr_sim.serve.hand_mirror as hm

    monkeypatch.setattr(hm, "MAX_PENDING_INPUTS", 50)
    for k in range(80):
        mirror._on_skeleton("left", _skeleton("left", T0_NS + k * FRAME_NS))
    assert not mirror.input_tick_due() and len(mirror._pending) == 50
    assert mirror.counts["dropped_unpaced"] == 30
