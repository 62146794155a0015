"""Test helpers for retargeting: skeletons from the Shadow model's own FK, bags written with rosbags,
and the publisher / subscriber processes of the live hand_retargeter test (run as scripts)."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

REPO = Path(__file__).resolve().parents[1]
MSG_FILE = REPO / "src" / "apr_msgs" / "msg" / "HandSkeleton.msg"
SKELETON_TYPE = "apr_msgs/msg/HandSkeleton"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
# Distance of the synthetic metacarpal joints behind the knuckles, along the palm axis (m).
METACARPAL_BACK = 0.06
TIP_LENGTH = 0.026


def shadow_skeleton(side: str, q24: np.ndarray) -> np.ndarray:
    """OpenXR joint positions (T, 26, 3) read off ``mj_kinematics`` of ``hands_model()`` posed at q24.

    Points lie on the Shadow segments' axes, so their bone vectors are the segments' z axes:
    wrist / palm on the palm body's z axis, proximal joints at the knuckles, metacarpals
    METACARPAL_BACK behind them along the palm axis, tips TIP_LENGTH along each distal body.
    """
    from apr_capture.hand_joints import JOINT_INDEX, NUM_JOINTS
    from apr_sim.hand_model import arm_qpos_addresses, hands_model
    from apr_sim.hand_spec import PREFIX

    model = hands_model()
    data = mujoco.MjData(model)
    pre = PREFIX[side]
    adr = arm_qpos_addresses(model, side)[3:]
    q24 = np.atleast_2d(q24)
    out = np.zeros((len(q24), NUM_JOINTS, 3))

    def frame(body: str) -> tuple[np.ndarray, np.ndarray]:
        b = data.body(pre + body)
        return b.xpos.copy(), b.xmat.reshape(3, 3).copy()

    for i, q in enumerate(q24):
        data.qpos[:] = model.qpos0
        data.qpos[adr] = q
        mujoco.mj_kinematics(model, data)
        palm_x, palm_r = frame("palm")
        out[i, JOINT_INDEX["wrist"]] = palm_x
        out[i, JOINT_INDEX["palm"]] = palm_x + palm_r @ [0, 0, 0.05]
        for f, code in (("index", "ff"), ("middle", "mf"), ("ring", "rf"), ("little", "lf")):
            prox = frame(code + "proximal")[0]
            out[i, JOINT_INDEX[f"{f}_proximal"]] = prox
            out[i, JOINT_INDEX[f"{f}_metacarpal"]] = prox - METACARPAL_BACK * palm_r[:, 2]
            out[i, JOINT_INDEX[f"{f}_intermediate"]] = frame(code + "middle")[0]
            dx, dr = frame(code + "distal")
            out[i, JOINT_INDEX[f"{f}_distal"]] = dx
            out[i, JOINT_INDEX[f"{f}_tip"]] = dx + dr @ [0, 0, TIP_LENGTH]
        out[i, JOINT_INDEX["thumb_metacarpal"]] = frame("thbase")[0]
        out[i, JOINT_INDEX["thumb_proximal"]] = frame("thhub")[0]
        dx, dr = frame("thdistal")
        out[i, JOINT_INDEX["thumb_distal"]] = dx
        out[i, JOINT_INDEX["thumb_tip"]] = dx + dr @ [0, 0, TIP_LENGTH]
    return out


def random_shadow_pose(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 24) HAND_JOINTS angles inside the limits, in the region where the retargeter's inverse is
    unique: flexions > 0 (angles are unsigned), J4 = LFJ5 = 0, thumb elevation THJ4 >= 0.2."""
    from apr_sim.hand_spec import HAND_JOINTS

    j = {name: i for i, name in enumerate(HAND_JOINTS)}
    q = np.zeros((n, len(HAND_JOINTS)))
    q[:, j["WRJ2"]] = rng.uniform(-0.5, 0.15, n)
    q[:, j["WRJ1"]] = rng.uniform(-0.65, 0.45, n)
    for f in ("FF", "MF", "RF", "LF"):
        for k in ("J3", "J2", "J1"):
            q[:, j[f + k]] = rng.uniform(0.05, 1.5, n)
    q[:, j["THJ5"]] = rng.uniform(-0.95, 0.95, n)
    q[:, j["THJ4"]] = rng.uniform(0.2, 1.15, n)
    q[:, j["THJ3"]] = rng.uniform(-0.19, 0.19, n)
    q[:, j["THJ2"]] = rng.uniform(-0.65, 0.65, n)
    q[:, j["THJ1"]] = rng.uniform(-0.24, 1.5, n)
    return q


def shadow_thumb_tip_in_palm(side: str, q24: np.ndarray) -> np.ndarray:
    """(T, 3) Shadow thumb tip (TIP_LENGTH along thdistal) in the palm body's frame, by mj_kinematics;
    the left hand's x is flipped so both sides read in the canonical (right-hand) coordinates."""
    from apr_sim.hand_model import arm_qpos_addresses, hands_model
    from apr_sim.hand_spec import PREFIX

    model = hands_model()
    data = mujoco.MjData(model)
    adr = arm_qpos_addresses(model, side)[3:]
    out = []
    for q in np.atleast_2d(q24):
        data.qpos[:] = model.qpos0
        data.qpos[adr] = q
        mujoco.mj_kinematics(model, data)
        palm, dist = data.body(PREFIX[side] + "palm"), data.body(PREFIX[side] + "thdistal")
        tip = dist.xpos + dist.xmat.reshape(3, 3) @ [0, 0, TIP_LENGTH]
        local = palm.xmat.reshape(3, 3).T @ (tip - palm.xpos)
        out.append(local * ([-1, 1, 1] if side == "left" else [1, 1, 1]))
    return np.array(out)
