"""Axis conversions into REP-103: known values, proper rotations, and consistency of pose maps."""

from __future__ import annotations

import numpy as np
from apr_capture.axes import (
    OPENXR_TO_REP103,
    UNITY_TO_REP103,
    convert_orientations,
    convert_positions,
    matrix_to_quat,
    quat_to_matrix,
)
from hypothesis import given, settings
from hypothesis import strategies as st

unit = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.1)


def test_known_axes():
    # OpenXR forward (-Z) is ROS +x, right (+X) is ROS -y, up (+Y) is ROS +z.
    # tol[any-x86] (block): signed permutation matrices: exact in float64
    np.testing.assert_allclose(convert_positions([0, 0, -1], OPENXR_TO_REP103), [1, 0, 0])
    np.testing.assert_allclose(convert_positions([1, 0, 0], OPENXR_TO_REP103), [0, -1, 0])
    np.testing.assert_allclose(convert_positions([0, 1, 0], OPENXR_TO_REP103), [0, 0, 1])
    # Unity forward (+Z) is ROS +x, right (+X) is ROS -y, up (+Y) is ROS +z.
    np.testing.assert_allclose(convert_positions([0, 0, 1], UNITY_TO_REP103), [1, 0, 0])
    np.testing.assert_allclose(convert_positions([1, 0, 0], UNITY_TO_REP103), [0, -1, 0])
    assert np.isclose(np.linalg.det(OPENXR_TO_REP103), 1.0)
    assert np.isclose(np.linalg.det(UNITY_TO_REP103), -1.0)


def test_identity_orientation_stays_identity():
    for basis in (OPENXR_TO_REP103, UNITY_TO_REP103):
        # tol[any-x86]: signed permutations of exact values; 1e-12 ≫ 1-ulp round-off
        np.testing.assert_allclose(convert_orientations([0, 0, 0, 1], basis), [0, 0, 0, 1], atol=1e-12)


def test_yaw_about_up_axis():
    # +90 deg about OpenXR +Y (up, turns -Z forward toward -X... i.e. to the left) is +90 about ROS +z.
    q = np.array([0, np.sin(np.pi / 4), 0, np.cos(np.pi / 4)])
    # tol[any-x86]: float64 of sin/cos(π/4) products; 1e-12 ≫ ulp
    np.testing.assert_allclose(convert_orientations(q, OPENXR_TO_REP103), [0, 0, q[1], q[3]], atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(unit, st.lists(st.floats(-2, 2), min_size=3, max_size=3))
def test_pose_map_is_consistent(q, v):
    """Rotating then converting equals converting then rotating, for both sources; results are SO(3)."""
    q = np.array(q) / np.linalg.norm(q)
    v = np.array(v)
    for basis in (OPENXR_TO_REP103, UNITY_TO_REP103):
        r_src = quat_to_matrix(q)
        r_ros = quat_to_matrix(convert_orientations(q, basis))
        # tol[any-x86]: float64 rotations of |v| ≤ 4: round-off ~1e-15 ≪ 1e-9
        np.testing.assert_allclose(r_ros @ (basis @ v), basis @ (r_src @ v), atol=1e-9)
        # tol[any-x86]: float64 det of a rotation: round-off ~1e-15 ≪ 1e-9
        np.testing.assert_allclose(np.linalg.det(r_ros), 1.0, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(unit)
def test_quat_matrix_roundtrip(q):
    q = np.array(q) / np.linalg.norm(q)
    back = matrix_to_quat(quat_to_matrix(q))
    # tol[any-x86]: float64 quat↔matrix round trip: ~1e-15 ≪ 1e-9 (unit q, |q| > 0.1 before)
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-9
