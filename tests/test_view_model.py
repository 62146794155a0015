"""apr_hand.view_model's view of the retargeted hands (drawn over the player's own while recording):
exact poses of the palms' and fingers' geoms, and the palm frame placed by the player's wrist joint."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
from apr_hand.model import arm_qpos_addresses, hands_model
from apr_hand.spec import HAND_JOINTS, SIDES
from apr_hand.view_model import body_poses, forward_kinematics, hand_view_message, palm_to_wrist_joint


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return hands_model()


def test_the_hand_view_holds_palms_and_fingers_only_and_fk_equals_mujoco(model):
    msg = json.loads(hand_view_message(model))
    view = msg["model"]
    palm = {s: msg["palm"][s] for s in SIDES}
    assert {view["bodies"][palm[s]]["name"] for s in SIDES} == {"lh_palm", "rh_palm"}
    names = {b["name"] for b in view["bodies"]}
    geoms = [g for g in range(model.ngeom) if model.body(model.geom_bodyid[g]).name in names
             and model.body(model.geom_bodyid[g]).name[3:] not in ("forearm", "wrist")
             and (model.geom_contype[g] or model.geom_conaffinity[g])]  # fmt: skip
    assert len(view["boxes"]) == len(geoms) > 30  # both hands' palm and finger geoms, no forearm
    drawn = {view["bodies"][b["body"]]["name"][3:] for b in view["boxes"]}
    assert "forearm" not in drawn and "wrist" not in drawn and {"palm", "mfdistal", "thdistal"} <= drawn
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    lo, hi = model.jnt_range.T
    for j in range(model.njnt):
        data.qpos[model.jnt_qposadr[j]] = rng.uniform(lo[j], hi[j]) if model.jnt_limited[j] else 0.0
    mujoco.mj_kinematics(model, data)
    arm_q = {s: data.qpos[arm_qpos_addresses(model, s)] for s in SIDES}
    centres, _ = forward_kinematics(view, arm_q)
    xmat = data.geom_xmat.reshape(-1, 3, 3)
    want = np.array([data.geom_xpos[g] + xmat[g] @ model.geom_aabb[g, :3] for g in geoms])
    # tol[any-x86]: the same float64 operations in another order: round-off, ≪ 1e-9 m
    np.testing.assert_allclose(centres, want, atol=1e-9)
    pos, _ = body_poses(view, arm_q)
    # tol[any-x86]: as above
    np.testing.assert_allclose(pos[palm["left"]], data.xpos[model.body("lh_palm").id], atol=1e-9)


@pytest.mark.parametrize("side", SIDES)
def test_the_palm_lies_in_the_wrist_joint_frame_as_a_hand_does(model, side):
    """In the player's wrist joint frame (-Z to the fingertips, +Y the back of the hand) the Shadow's
    middle knuckle lies ahead along -Z, a flexing finger moves toward -Y, and the wrist pivot is the
    origin: the robot hand lies over the player's, palm on palm."""
    align = palm_to_wrist_joint(model, side)
    rot = align[:3, :3]
    # tol[any-x86]: a rotation built from unit vectors: orthonormal to round-off
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) > 0
    data = mujoco.MjData(model)
    prefix = {"left": "lh_", "right": "rh_"}[side]
    palm = model.body(prefix + "palm").id

    def wrist_frame(world):  # a world point -> the wrist joint frame, through the palm's pose
        r = data.xmat[palm].reshape(3, 3)
        return align[:3, :3] @ (r.T @ (world - data.xpos[palm])) + align[:3, 3]

    mujoco.mj_kinematics(model, data)
    pivot = wrist_frame(data.xanchor[model.joint(prefix + "WRJ1").id])
    knuckle = wrist_frame(data.xpos[model.body(prefix + "mfknuckle").id])
    tip0 = wrist_frame(data.xpos[model.body(prefix + "mfdistal").id])
    # tol[any-x86]: float64 kinematics of the compiled model: round-off
    np.testing.assert_allclose(pivot, 0.0, atol=1e-12)
    # tol[any-x86]: on the axis it defines, to float64 round-off
    assert knuckle[2] < -0.05 and np.hypot(knuckle[0], knuckle[1]) < 1e-9  # ahead, on the axis
    data.qpos[model.jnt_qposadr[model.joint(prefix + "MFJ3").id]] = 1.0
    mujoco.mj_kinematics(model, data)
    tip1 = wrist_frame(data.xpos[model.body(prefix + "mfdistal").id])
    assert tip1[1] - tip0[1] < -0.02  # flexing moves the fingertip to the palm side (-Y)
    # The index finger sits on the thumb's side: +X for a left hand, -X for a right (WebXR's frames)
    index = wrist_frame(data.xpos[model.body(prefix + "ffknuckle").id])
    little = wrist_frame(data.xpos[model.body(prefix + "lfknuckle").id])
    assert len(HAND_JOINTS) == 24 and (index[0] - little[0]) * (1 if side == "left" else -1) > 0.03
