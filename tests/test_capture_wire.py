"""Wire-format parser: known conversions, palm synthesis, Unity order, typed rejections, fuzzing."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from apr_capture.axes import OPENXR_TO_REP103, UNITY_TO_REP103
from apr_capture.wire import (
    UNITY_TO_OPENXR,
    WireLimits,
    encode_frame,
    hand_to_wire,
    parse_frame,
)
from apr_hand.openxr import JOINT_INDEX, LEFT, NUM_JOINTS, PALM, RIGHT, WRIST
from capture_helpers import xr_hand
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from apr_capture import errors

T0 = 1_700_000_000.0


def frame(hands, source="openxr", t=T0) -> str:
    return encode_frame(t, hands, source=source)


def both(n=NUM_JOINTS, phase=0.0):
    return [hand_to_wire(s, *xr_hand(s, phase, n)) for s in ("left", "right")]


def test_openxr_values_converted():
    out = parse_frame(frame(both()))
    assert [h.handedness for h in out.hands] == [LEFT, RIGHT]
    pos, _, radii = xr_hand("left")
    left = out.hands[0]
    # tol[any-x86]: decimal wire values parse back exactly; a signed permutation adds no round-off
    np.testing.assert_allclose(left.positions, np.round(pos, 5) @ OPENXR_TO_REP103.T, atol=1e-12)
    # tol[any-x86]: decimal wire values parse back exactly
    np.testing.assert_allclose(left.radii, np.round(radii, 5), atol=1e-6)
    assert left.valid.all() and left.tracked and left.is_consistent()
    assert out.t == T0 and out.source == "openxr"


def test_webxr_palm_synthesised():
    out = parse_frame(frame(both(n=25), source="webxr"))
    h = out.hands[1]
    mc, px = JOINT_INDEX["middle_metacarpal"], JOINT_INDEX["middle_proximal"]
    # tol[any-x86]: the same float64 midpoint on both sides: ≤ 1 ulp
    np.testing.assert_allclose(h.positions[PALM], 0.5 * (h.positions[mc] + h.positions[px]), atol=1e-12)
    # tol[any-x86]: a copy: exact
    np.testing.assert_allclose(h.orientations[PALM], h.orientations[mc], atol=1e-12)
    # Joint k of the 25 lands at index k + 1.
    pos, _, _ = xr_hand("right", n=25)
    # tol[any-x86]: decimal wire values parse back exactly; a signed permutation adds no round-off
    np.testing.assert_allclose(h.positions[WRIST], np.round(pos[0], 5) @ OPENXR_TO_REP103.T, atol=1e-12)
    assert h.valid.all()


def test_webxr_palm_invalid_when_parent_missing():
    hand = hand_to_wire("left", *xr_hand("left", n=25))
    hand["joints"][JOINT_INDEX["middle_proximal"] - 1] = None
    h = parse_frame(frame([hand], source="webxr")).hands[0]
    assert not h.valid[PALM] and not h.valid[JOINT_INDEX["middle_proximal"]]
    assert h.valid.sum() == NUM_JOINTS - 2 and h.is_consistent()


def test_unity_order_and_axes():
    pos, quat, radii = xr_hand("left")
    pos_u = pos[list(UNITY_TO_OPENXR)]  # what a Unity app would send: Wrist, Palm, ...
    wire = hand_to_wire("left", pos_u, quat[list(UNITY_TO_OPENXR)], radii)
    h = parse_frame(frame([wire], "unity")).hands[0]
    # tol[any-x86]: decimal wire values parse back exactly; a signed permutation adds no round-off
    np.testing.assert_allclose(h.positions, np.round(pos, 5) @ UNITY_TO_REP103.T, atol=1e-12)


def test_untracked_hand_has_no_pose():
    out = parse_frame(frame([{"hand": "right", "tracked": False}]))
    h = out.hands[0]
    assert not h.tracked and not h.valid.any() and not h.positions.any() and h.is_consistent()


@pytest.mark.parametrize(
    ("mutate", "exc"),
    [
        (lambda f: "{not json", errors.MalformedFrameError),
        (lambda f: f.replace('"t":', '"t":NaN,"x":'), errors.NonFiniteValueError),
        (lambda f: f.replace("0.9", "Infinity", 1), errors.NonFiniteValueError),
        (lambda f: f.replace("0.9", "1e400", 1), errors.NonFiniteValueError),
        (lambda f: f.replace("0.9", "900.0", 1), errors.AbsurdValueError),
        (lambda f: f.replace('"t":1700000000.0', '"t":-1'), errors.TimestampError),
        (lambda f: f.replace('"t":1700000000.0', '"t":1700000000000'), errors.TimestampError),
        (lambda f: f.replace('"t":1700000000.0,', ""), errors.TimestampError),
        (lambda f: f.replace('"right"', '"left"'), errors.MalformedFrameError),
        (lambda f: f.replace('"openxr"', '"vive"'), errors.MalformedFrameError),
        (lambda f: f + " " * 70000, errors.OversizedFrameError),
        (lambda f: json.dumps([1]), errors.MalformedFrameError),
    ],
)
def test_rejections_are_typed(mutate, exc):
    with pytest.raises(exc) as info:
        parse_frame(mutate(frame(both())))
    assert str(info.value)  # names the problem


def test_wrong_joint_count():
    hand = hand_to_wire("left", *xr_hand("left", n=24))
    with pytest.raises(errors.JointCountError, match="24 joints"):
        parse_frame(frame([hand]))


def test_spread_out_hand_is_absurd():
    pos, quat, radii = xr_hand("left")
    pos[JOINT_INDEX["index_tip"]] += [0.0, 2.0, 0.0]
    with pytest.raises(errors.AbsurdValueError, match="spans"):
        parse_frame(frame([hand_to_wire("left", pos, quat, radii)]))


def test_zero_quaternion_is_absurd():
    pos, quat, radii = xr_hand("left")
    quat[3] = 0.0
    with pytest.raises(errors.AbsurdValueError, match="norm"):
        parse_frame(frame([hand_to_wire("left", pos, quat, radii)]))


def test_limits_are_configurable():
    with pytest.raises(errors.OversizedFrameError):
        parse_frame(frame(both()), WireLimits(max_frame_bytes=100))


# --- fuzzing: only WireFormatError ever escapes, and every accepted frame is consistent -------------

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=6) | st.dictionaries(st.text(max_size=8), kids, max_size=6),
    max_leaves=40,
)


def _check(data):
    try:
        out = parse_frame(data)
    except errors.WireFormatError:
        return
    assert 1 <= len(out.hands) <= 2 and math.isfinite(out.t)
    for h in out.hands:
        assert h.is_consistent()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=300))
def test_fuzz_bytes(data):
    _check(data)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(json_values)
def test_fuzz_json_structures(value):
    _check(json.dumps(value))


keys = st.sampled_from(["v", "t", "source", "frame", "hands", "hand", "tracked", "confidence", "joints"])


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_fuzz_mutated_valid_frames(data):
    """Replace a random node of a valid frame by a random JSON value."""
    obj = json.loads(frame(both(n=data.draw(st.sampled_from([25, 26]))), source="webxr"))
    node, key = obj, None
    for _ in range(data.draw(st.integers(0, 4))):
        if isinstance(node, dict) and node:
            key = data.draw(st.sampled_from(sorted(node)))
        elif isinstance(node, list) and node:
            key = data.draw(st.integers(0, len(node) - 1))
        else:
            break
        parent, node = node, node[key]
    if key is None:
        obj[data.draw(keys)] = data.draw(json_values)
    else:
        parent[key] = data.draw(json_values | st.floats(-1e3, 1e3))
    _check(json.dumps(obj))
    _check(obj)
