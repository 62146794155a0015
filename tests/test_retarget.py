"""Retargeting math: ground truth from known angles, rigid-transform invariance, mirror symmetry, limits."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from apr_hand.limits import hand_joint_limits
from apr_hand.model import hands_model
from apr_hand.spec import HAND_JOINTS, prefixed
from apr_retarget.errors import RetargetInputError
from apr_retarget.fingers import long_finger_flexion
from apr_retarget.palm_frame import palm_frame
from apr_retarget.retarget import FINGER_SLOTS, StreamRetargeter, retarget
from apr_retarget.rotations import (
    angle_between,
    euler_yxz_to_matrix,
    matrix_to_euler_yxz,
    matrix_to_quat_xyzw,
    quat_xyzw_to_matrix,
    safe_arccos,
)
from apr_retarget.synthetic_hand import HumanPose, canonical_skeleton, human_skeleton, random_rotation
from apr_retarget.thumb import thumb_base_rotation
from retarget_helpers import random_shadow_pose, shadow_skeleton, shadow_thumb_tip_in_palm

J = {n: i for i, n in enumerate(HAND_JOINTS)}
SIDES = ("left", "right")


def _random_human(rng: np.random.Generator, t: int) -> HumanPose:
    wrist = np.stack([rng.uniform(-0.6, 0.6, t), rng.uniform(-1.0, 1.0, t), rng.uniform(-1.0, 1.0, t)], -1)
    wrist[0] = 0.0  # the first frame is the default wrist reference
    return HumanPose(
        flexion=rng.uniform(0.0, 2.0, (t, 4, 3)),
        wrist=wrist,
        thumb_spread=rng.uniform(-0.3, 0.5, t),
        thumb_oppose=rng.uniform(0.0, 0.8, t),
        thumb_curl=rng.uniform(0.0, 1.0, (t, 2)),
    )


@pytest.mark.parametrize("side", SIDES)
def test_analytic_chain_recovers_flexion_and_wrist(side: str) -> None:
    rng = np.random.default_rng(0)
    pose = _random_human(rng, 200)
    pos, _ = human_skeleton(pose, 200, side, random_rotation(rng), rng.normal(size=3))
    q = retarget(pos, side, attenuation=1.0, clamp=False)
    # tol[any-x86] (block): float64 geometry, angles by atan2: ~1e-15 (SVML's ≤ 4 ulp included) ≪ 1e-6
    np.testing.assert_allclose(q[:, FINGER_SLOTS], pose.flexion, atol=1e-6)
    np.testing.assert_allclose(q[:, J["WRJ2"]], pose.wrist[:, 0], atol=1e-6)  # yaw
    np.testing.assert_allclose(q[:, J["WRJ1"]], pose.wrist[:, 1], atol=1e-6)  # pitch
    q08 = retarget(pos, side, clamp=False)  # default attenuation 0.8
    np.testing.assert_allclose(q08[:, [J["WRJ2"], J["WRJ1"]]], 0.8 * pose.wrist[:, :2], atol=1e-6)
    for j in ("FFJ4", "MFJ4", "RFJ4", "LFJ4", "LFJ5"):
        assert np.all(q[:, J[j]] == 0.0)


@pytest.mark.parametrize("side", SIDES)
def test_mujoco_fk_ground_truth_recovers_every_joint(side: str) -> None:
    """Skeletons read off the Shadow model's own FK at known angles come back to 1e-6 rad, thumb too,
    under the overflow split (it keeps a THJ3 inside its range as it is; the default least_strain
    split recovers the thumb up to the split: tests/test_thumb_split.py)."""
    rng = np.random.default_rng(1)
    q_true = random_shadow_pose(rng, 120)
    q_true[0, [J["WRJ2"], J["WRJ1"]]] = 0.0  # reference frame = the forearm-aligned wrist
    q = retarget(shadow_skeleton(side, q_true), side, attenuation=1.0, thumb_split="overflow")
    # tol[any-x86]: MuJoCo FK → retarget in float64: ~1e-12 ≪ 1e-6
    np.testing.assert_allclose(q, q_true, atol=1e-6)


def test_given_neutral_reference_replaces_first_frame() -> None:
    rng = np.random.default_rng(2)
    q_true = random_shadow_pose(rng, 20)
    neutral = np.zeros((1, 24))
    ref = palm_frame(shadow_skeleton("right", neutral), "right")[0]
    q = retarget(shadow_skeleton("right", q_true), "right", reference=ref, attenuation=1.0)
    # tol[any-x86]: float64 geometry: ~1e-12 ≪ 1e-6
    np.testing.assert_allclose(q[:, :2], q_true[:, :2], atol=1e-6)


@pytest.mark.parametrize("side", SIDES)
def test_invariant_to_global_rigid_transforms(side: str) -> None:
    rng = np.random.default_rng(3)
    pose = _random_human(rng, 50)
    base, _ = human_skeleton(pose, 50, side)
    q0 = retarget(base, side)
    for _ in range(5):
        rot, trans = random_rotation(rng), rng.uniform(-2, 2, 3)
        q = retarget(base @ rot.T + trans, side)
        # tol[any-x86]: float64 rigid transform of O(2) positions; angles by atan2: ~1e-14 ≪ 1e-9
        np.testing.assert_allclose(q, q0, atol=1e-9)


def test_left_right_mirror_symmetry() -> None:
    """A mirrored right hand, read as a left hand, gives the same joint values (and vice versa)."""
    rng = np.random.default_rng(4)
    pose = _random_human(rng, 80)
    right, _ = human_skeleton(pose, 80, "right", random_rotation(rng), rng.normal(size=3))
    plane = np.linalg.qr(rng.normal(size=(3, 3)))[0][:, 0]  # any mirror plane works
    mirror = np.eye(3) - 2 * np.outer(plane, plane)
    q_right = retarget(right, "right")
    q_left = retarget(right @ mirror.T, "left")
    # tol[any-x86]: float64 reflection; angles by atan2: ~1e-14 ≪ 1e-9
    np.testing.assert_allclose(q_left, q_right, atol=1e-9)
    # The side matters: a right hand read as a left one flips the palm normal and the thumb side.
    # tol[any-x86]: a different reading: differs by far more than 1e-3
    assert not np.allclose(retarget(right, "left"), q_right, atol=1e-3)


@pytest.mark.parametrize("side", SIDES)
def test_joint_limits_from_mjcf_are_respected(side: str) -> None:
    model = hands_model()
    lim = hand_joint_limits(side)
    np.testing.assert_array_equal(
        lim, model.jnt_range[[model.joint(n).id for n in prefixed(side, HAND_JOINTS)]]
    )
    rng = np.random.default_rng(5)
    pose = _random_human(rng, 300)
    pose.flexion = rng.uniform(0.0, np.pi, (300, 4, 3))  # beyond the Shadow's 90 degrees
    pose.wrist = rng.uniform(-1.5, 1.5, (300, 3))
    pos, _ = human_skeleton(pose, 300, side)
    noisy = pos + rng.normal(scale=0.02, size=pos.shape)  # jittery tracking: arbitrary bone directions
    for p in (pos, noisy):
        q = retarget(p, side)
        assert np.isfinite(q).all()
        assert np.all(q >= lim[:, 0]) and np.all(q <= lim[:, 1])
    q = retarget(pos, side)
    raw = retarget(pos, side, clamp=False)
    over = raw > lim[:, 1]
    assert over.any()
    np.testing.assert_array_equal(q[over], np.broadcast_to(lim[:, 1], q.shape)[over])


def test_thumb_geometry_matches_mjcf() -> None:
    """The axes the thumb heuristic assumes are the compiled right hand's."""
    model = hands_model()
    # tol[any-x86]: the MJCF quaternion is written to ~6 digits
    np.testing.assert_allclose(thumb_base_rotation(), euler_yxz_to_matrix(np.pi / 4, 0, 0)[...], atol=1e-5)
    axes = {j: model.jnt_axis[model.joint("rh_" + j).id] for j in ("THJ5", "THJ4", "THJ3", "THJ2", "THJ1")}
    # tol[any-x86] (block): unit MJCF axes compile to exact ±1/0
    np.testing.assert_allclose(axes["THJ5"], [0, 0, -1])
    np.testing.assert_allclose(axes["THJ4"], [1, 0, 0])
    np.testing.assert_allclose(axes["THJ3"], [1, 0, 0])
    np.testing.assert_allclose(axes["THJ2"], [0, -1, 0])
    np.testing.assert_allclose(axes["THJ1"], [1, 0, 0])
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, model.body("rh_thdistal").quat)
    # tol[any-x86]: the MJCF quaternion is written to ~6 digits
    np.testing.assert_allclose(m.reshape(3, 3) @ [1, 0, 0], [0, -1, 0], atol=1e-6)  # = thmiddle's -y


@pytest.mark.parametrize(
    ("motion", "start", "end"),
    [
        ("curl", HumanPose(thumb_curl=np.array([0.0, 0.0])), HumanPose(thumb_curl=np.array([0.7, 0.9]))),
        ("oppose", HumanPose(thumb_oppose=0.0), HumanPose(thumb_oppose=0.8)),
        ("spread", HumanPose(thumb_spread=0.0), HumanPose(thumb_spread=0.5)),
    ],
)
@pytest.mark.parametrize("side", SIDES)
def test_thumb_motion_becomes_the_same_shadow_motion(side: str, motion: str, start, end) -> None:
    """The Shadow thumb tip moves the way the human tip moves (palm frame, cosine > 0.8)."""
    human = [canonical_skeleton(p, 1)[0, 5] for p in (start, end)]  # thumb tip, canonical palm frame
    pos = [human_skeleton(p, 1, side)[0] for p in (start, end)]
    q = np.concatenate([retarget(p, side) for p in pos])
    shadow = shadow_thumb_tip_in_palm(side, q)
    dh, ds = human[1] - human[0], shadow[1] - shadow[0]
    cosine = dh @ ds / np.linalg.norm(dh) / np.linalg.norm(ds)
    assert cosine > 0.8, (motion, cosine, dh, ds)
    assert np.linalg.norm(ds) > 0.3 * np.linalg.norm(dh)  # and it moves a comparable amount


def test_angles_are_safe_at_zero_and_pi() -> None:
    a = np.array([[1.0, 0.0, 0.0]] * 4)
    b = np.array([[2.0, 0.0, 0.0], [-3.0, 0.0, 0.0], [1.0, 1e-9, 0.0], [-1.0, 1e-9, 0.0]])
    # tol[any-x86]: atan2 of exact inputs: ≤ 4 ulp (SVML on AVX-512) ≪ 1e-15 + rtol 1e-7·|angle|
    np.testing.assert_allclose(angle_between(a, b), [0.0, np.pi, 1e-9, np.pi - 1e-9], atol=1e-15)
    assert safe_arccos(np.array(1.0 + 1e-12)) == 0.0 and safe_arccos(np.array(-1.0 - 1e-12)) == np.pi
    straight = canonical_skeleton(HumanPose(), 1)
    # tol[any-x86]: straight fingers: atan2 of ~1e-17 cross products ≪ 1e-12
    np.testing.assert_allclose(long_finger_flexion(straight), 0.0, atol=1e-12)


def test_euler_and_quaternion_round_trips() -> None:
    rng = np.random.default_rng(6)
    yaw, pitch, roll = rng.uniform(-3, 3, 100), rng.uniform(-1.5, 1.5, 100), rng.uniform(-3, 3, 100)
    r = euler_yxz_to_matrix(yaw, pitch, roll)
    for got, want in zip(matrix_to_euler_yxz(r), (yaw, pitch, roll), strict=True):
        # tol[any-x86]: float64 Euler round trip away from gimbal lock (|pitch| ≤ 1.5): ~1e-14 ≪ 1e-9
        np.testing.assert_allclose(got, want, atol=1e-9)
    # tol[any-x86]: float64 quaternion round trip of O(1) entries: ~1e-15 ≪ 1e-12
    np.testing.assert_allclose(quat_xyzw_to_matrix(matrix_to_quat_xyzw(r)), r, atol=1e-12)


def test_bad_input_raises_clear_errors() -> None:
    pos, _ = human_skeleton(HumanPose(), 3)
    with pytest.raises(RetargetInputError, match=r"shape \(T, 26, 3\)"):
        retarget(pos[:, :25], "right")
    bad = pos.copy()
    bad[1, 7, 0] = np.nan
    with pytest.raises(RetargetInputError, match=r"frame\(s\) \[1\]"):
        retarget(bad, "right")
    with pytest.raises(RetargetInputError, match="side"):
        retarget(pos, "up")


def test_stream_retargeter_matches_batch_and_resets_reference() -> None:
    rng = np.random.default_rng(7)
    pose = _random_human(rng, 10)
    pos, _ = human_skeleton(pose, 10, "left", random_rotation(rng))
    stream = StreamRetargeter("left")
    # tol[any-x86]: the same float64 ops per frame and batched: a few ulp ≪ 1e-12
    np.testing.assert_allclose(np.array([stream(p) for p in pos]), retarget(pos, "left"), atol=1e-12)
    stream.reset()
    # tol[any-x86]: the reference frame itself: angles ~1e-16 ≪ allclose's 1e-8
    assert np.allclose(stream(pos[5])[:2], 0.0)  # the new reference
