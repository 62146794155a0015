"""The sim as a viewer draws it (issue 31): a view model of both hands and the keyboard, sent once,
that turns the mirror's published joint states into exact poses of every collision geom.

What travels per frame is the smallest exact state: the 27 arm joints of each hand
(``sim/hands/{side}/joint_states``) and the 88 key angles (``piano/keys``' positions). The view model
(``view_model``) carries what a viewer needs to place the geoms from them: each body's parent, its
offset from the parent (``body_pos``, ``body_quat``), its joints (slide or hinge: axis, anchor, and
which published value drives it), and each collision geom as an oriented box (MuJoCo's own
``geom_aabb`` of the geom: a box's exact extent; a capsule's, cylinder's, sphere's or mesh's
bounding box). ``forward_kinematics`` is MuJoCo's ``mj_kinematics`` for these joint types, in numpy:
the reference the WebXR page's JavaScript mirrors (``tests/test_sim_view.py`` checks it against
MuJoCo's geom poses).

``placement`` maps the sim's world into the tracking frame (REP-103) from the mirror's calibration:
the inverse of ``mirror_calibration``'s mapping, through the midpoint of both hands, so the keyboard
lies where the player rested their hands (each drawn hand then sits a constant offset from the
player's own: the sim's hand spacing is not the player's).
"""

from __future__ import annotations

import json
from functools import lru_cache
from typing import Any, Final

import mujoco
import numpy as np
from apr_hand.spec import ARM_JOINTS, SIDES, Side

from apr_sim.serve.mirror_calibration import BODY_TO_KEYBOARD, Calibration, rot_z
from apr_sim.world.piano_geometry import NUM_KEYS

VIEW_VERSION: Final[int] = 1
"""Bumped when the view model's layout changes (the page refuses another version)."""
PREFIX: Final[dict[Side, str]] = {"left": "lh_", "right": "rh_"}
JOINT_TYPES: Final[dict[int, str]] = {
    int(mujoco.mjtJoint.mjJNT_SLIDE): "slide",
    int(mujoco.mjtJoint.mjJNT_HINGE): "hinge",
}


def _joint_source(name: str) -> tuple[str, int] | None:
    """Which published value drives a joint: (side, index in ARM_JOINTS) or ("key", k)."""
    for side in SIDES:
        if name.startswith(PREFIX[side]) and name[3:] in ARM_JOINTS:
            return side, ARM_JOINTS.index(name[3:])
    if name.startswith("key_") and name[4:].isdigit() and int(name[4:]) < NUM_KEYS:
        return "key", int(name[4:])
    return None


def _geom_kind(model: mujoco.MjModel, g: int) -> str | None:
    """``left``/``right`` for a hand's collision geom, ``key`` for a key's, None for anything else."""
    body = model.body(model.geom_bodyid[g]).name
    for side in SIDES:
        if body.startswith(PREFIX[side]):
            return side if (model.geom_contype[g] or model.geom_conaffinity[g]) else None
    return "key" if body.startswith("key_") else None


def view_model(model: mujoco.MjModel) -> dict[str, Any]:
    """The hands' and keys' bodies, joints and collision boxes of ``model`` (``world.env_model``'s
    scene), JSON-ready (lists of floats; quaternions w, x, y, z; body order parents first)."""
    kinds = {g: kind for g in range(model.ngeom) if (kind := _geom_kind(model, g)) is not None}
    geoms = list(kinds)
    needed: set[int] = set()
    for g in geoms:
        b = int(model.geom_bodyid[g])
        while b != 0 and b not in needed:
            needed.add(b)
            b = int(model.body_parentid[b])
    order = sorted(needed)  # MuJoCo numbers a parent before its children
    index = {b: i for i, b in enumerate(order)}
    bodies = []
    for b in order:
        joints = []
        for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
            kind = JOINT_TYPES.get(int(model.jnt_type[j]))
            source = _joint_source(model.joint(j).name)
            if kind is None or source is None:
                raise ValueError(f"joint {model.joint(j).name!r}: the view model knows slides and hinges "
                                 "of the hands' arm joints and the keys only")  # fmt: skip
            joints.append({
                "type": kind, "axis": model.jnt_axis[j].tolist(), "anchor": model.jnt_pos[j].tolist(),
                "ref": float(model.qpos0[model.jnt_qposadr[j]]), "source": source[0], "index": source[1],
            })  # fmt: skip
        parent = int(model.body_parentid[b])
        bodies.append({
            "name": model.body(b).name, "parent": index.get(parent, -1),
            "pos": model.body_pos[b].tolist(), "quat": model.body_quat[b].tolist(), "joints": joints,
        })  # fmt: skip
    boxes = []
    for g in geoms:
        centre, half = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, model.geom_quat[g])
        boxes.append({
            "body": index[int(model.geom_bodyid[g])], "kind": kinds[g],
            "centre": (model.geom_pos[g] + rot.reshape(3, 3) @ centre).tolist(),  # in the body's frame
            "quat": model.geom_quat[g].tolist(), "half": half.tolist(), "rgba": model.geom_rgba[g].tolist(),
        })  # fmt: skip
    return {"version": VIEW_VERSION, "bodies": bodies, "boxes": boxes, "arm_joints": list(ARM_JOINTS)}


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(4)
    mujoco.mju_mulQuat(out, a, b)
    return out


def _quat_rot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``v`` rotated by the unit quaternion ``q`` (w, x, y, z)."""
    out = np.empty(3)
    mujoco.mju_rotVecQuat(out, np.asarray(v, float), q)
    return out


def forward_kinematics(
    view: dict[str, Any], arm_q: dict[str, np.ndarray], key_q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World centres (B, 3) and unit quaternions (B, 4) of the view's boxes for the arm joints
    ``arm_q[side]`` (27,) (``ARM_JOINTS`` order) and the key angles ``key_q`` (88,): MuJoCo's
    ``mj_kinematics`` for slides and hinges (a joint moves by its value minus its ``ref``)."""
    values = {"left": np.asarray(arm_q["left"], float), "right": np.asarray(arm_q["right"], float),
              "key": np.asarray(key_q, float)}  # fmt: skip
    pos, quat = [], []
    for body in view["bodies"]:
        p0, q0 = (np.zeros(3), np.array([1.0, 0, 0, 0])) if body["parent"] < 0 else (
            pos[body["parent"]], quat[body["parent"]])  # fmt: skip
        p = p0 + _quat_rot(q0, np.asarray(body["pos"]))
        q = _quat_mul(q0, np.asarray(body["quat"]))
        for joint in body["joints"]:
            angle = values[joint["source"]][joint["index"]] - joint["ref"]
            axis = np.asarray(joint["axis"])
            if joint["type"] == "slide":
                p = p + _quat_rot(q, axis) * angle
            else:  # hinge about its anchor
                anchor_world = p + _quat_rot(q, np.asarray(joint["anchor"]))
                local = np.empty(4)
                mujoco.mju_axisAngle2Quat(local, axis, angle)  # the axis is unit: MuJoCo's compiler
                q = _quat_mul(q, local)
                q = q / np.linalg.norm(q)
                p = anchor_world - _quat_rot(q, np.asarray(joint["anchor"]))
        pos.append(p)
        quat.append(q)
    centres = np.array(
        [pos[b["body"]] + _quat_rot(quat[b["body"]], np.asarray(b["centre"])) for b in view["boxes"]]
    )
    quats = np.array([_quat_mul(quat[b["body"]], np.asarray(b["quat"])) for b in view["boxes"]])
    return centres, quats


def placement(calibration: Calibration, sim_wrists: dict[str, np.ndarray], scale: float) -> np.ndarray:
    """4×4 similarity that maps a point of the sim's world to the tracking frame (REP-103):
    p = p_mid + Rz(θ)·K·(x − x_mid) / scale, the inverse of ``mirror_calibration``'s mapping, with
    p_mid the mean resting wrist at calibration and x_mid the mean sim wrist at the rest pose."""
    if scale <= 0:
        raise ValueError(f"scale must be > 0, got {scale}")
    p_mid = np.mean([calibration.wrist[s] for s in SIDES], axis=0)
    x_mid = np.mean([np.asarray(sim_wrists[s], float) for s in SIDES], axis=0)
    linear = rot_z(calibration.heading) @ BODY_TO_KEYBOARD.T / scale
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = linear, p_mid - linear @ x_mid
    return out


@lru_cache(maxsize=4)
def _view_json(model: mujoco.MjModel) -> str:
    return json.dumps(view_model(model), separators=(",", ":"))


def view_message(
    model: mujoco.MjModel, calibration: Calibration | None, rest_wrists: dict[str, np.ndarray], scale: float
) -> str:
    """``mirror/view``'s JSON: ``{"type": "sim_view", "model": view_model, "placement": 4×4 rows or
    null before a calibration, "scale"}`` (the model's part built once per model)."""
    place = None if calibration is None else placement(calibration, rest_wrists, scale).tolist()
    head = json.dumps({"type": "sim_view", "version": VIEW_VERSION, "placement": place, "scale": scale})
    return head[:-1] + ',"model":' + _view_json(model) + "}"
