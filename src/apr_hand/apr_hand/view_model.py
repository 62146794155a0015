"""A robot scene as a viewer draws it: bodies, joints and each collision geom as an oriented box,
sent once, that turn published joint states into exact poses of every geom (issue 31).

What travels per frame is the smallest exact state: the 27 arm joints of each hand and, in the piano
world, the 88 key angles. The view model (``view_model``) carries what a viewer needs to place the
geoms from them: each body's parent, its offset from the parent (``body_pos``, ``body_quat``), its
joints (slide or hinge: axis, anchor, and which published value drives it), and each collision geom
as an oriented box (MuJoCo's own ``geom_aabb`` of the geom: a box's exact extent; a capsule's,
cylinder's, sphere's or mesh's bounding box). ``forward_kinematics`` is MuJoCo's ``mj_kinematics``
for these joint types, in numpy: the reference the WebXR page's JavaScript mirrors
(``tests/test_sim_view.py`` checks it against MuJoCo's geom poses).

Two scenes use it: the live mirror's piano world (``apr_sim.serve.sim_view``) and, while a
reference is recorded, the retargeted hands drawn over the player's own (``hand_view_message``:
``hands_model()``'s palms and fingers, each placed by the player's tracked wrist).
"""

from __future__ import annotations

import json
from collections.abc import Collection
from typing import Any, Final

import mujoco
import numpy as np

from apr_hand.constants import NUM_KEYS
from apr_hand.spec import ARM_JOINTS, PREFIX, SIDES, Side

VIEW_VERSION: Final[int] = 1
"""Bumped when the view model's layout changes (the page refuses another version)."""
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


def view_model(model: mujoco.MjModel, under: Collection[str] = ()) -> dict[str, Any]:
    """The hands' and keys' bodies, joints and collision boxes of ``model`` (``world.env_model``'s
    scene, or ``hands_model()``), JSON-ready (lists of floats; quaternions w, x, y, z; body order
    parents first). ``under``: only the geoms of these bodies and their descendants (e.g. the palms)."""
    kinds = {g: kind for g in range(model.ngeom) if (kind := _geom_kind(model, g)) is not None}
    if under:
        roots = {model.body(name).id for name in under}

        def inside(b: int) -> bool:
            while b != 0 and b not in roots:
                b = int(model.body_parentid[b])
            return b != 0

        kinds = {g: k for g, k in kinds.items() if inside(int(model.geom_bodyid[g]))}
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


def body_poses(
    view: dict[str, Any], arm_q: dict[str, np.ndarray], key_q: np.ndarray | None = None
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """World positions and unit quaternions of the view's bodies for the arm joints ``arm_q[side]``
    (27,) (``ARM_JOINTS`` order) and the key angles ``key_q`` (88,): MuJoCo's ``mj_kinematics`` for
    slides and hinges (a joint moves by its value minus its ``ref``)."""
    values = {side: np.asarray(q, float) for side, q in arm_q.items()}
    values["key"] = np.zeros(NUM_KEYS) if key_q is None else np.asarray(key_q, float)
    pos: list[np.ndarray] = []
    quat: list[np.ndarray] = []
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
    return pos, quat


def forward_kinematics(
    view: dict[str, Any], arm_q: dict[str, np.ndarray], key_q: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """World centres (B, 3) and unit quaternions (B, 4) of the view's boxes (``body_poses``)."""
    pos, quat = body_poses(view, arm_q, key_q)
    centres = np.array(
        [pos[b["body"]] + _quat_rot(quat[b["body"]], np.asarray(b["centre"])) for b in view["boxes"]]
    )
    quats = np.array([_quat_mul(quat[b["body"]], np.asarray(b["quat"])) for b in view["boxes"]])
    return centres, quats


# --- the retargeted hand drawn over the player's own (recording a reference, no mirror) ----------
PALM_BODY: Final[str] = "palm"
WRIST_JOINT: Final[str] = "WRJ1"


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def palm_to_wrist_joint(model: mujoco.MjModel, side: Side) -> np.ndarray:
    """4×4 that maps the Shadow palm body's frame into the frame of the player's WebXR/OpenXR
    wrist joint (-Z toward the fingertips, +Y out of the back of the hand, origin at the wrist):
    the Shadow's fingers (wrist pivot → middle knuckle) along -Z, the side its fingers flex toward
    along -Y, its wrist pivot (``WRJ1``'s anchor) at the origin. Read off ``model`` at q = 0."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    prefix = PREFIX[side]
    palm = model.body(prefix + PALM_BODY).id
    r_palm = data.xmat[palm].reshape(3, 3)

    def in_palm(world: np.ndarray) -> np.ndarray:
        return r_palm.T @ (world - data.xpos[palm])

    wrj1 = model.joint(prefix + WRIST_JOINT)
    pivot = in_palm(data.xanchor[wrj1.id])
    knuckle = in_palm(data.xpos[model.body(prefix + "mfknuckle").id])
    tip = model.body(prefix + "mfdistal").id
    tip0 = in_palm(data.xpos[tip])
    data.qpos[model.jnt_qposadr[model.joint(prefix + "MFJ3").id]] = 0.5  # flex the middle finger
    mujoco.mj_kinematics(model, data)
    flexed = r_palm.T @ (data.xpos[tip] - data.xpos[palm])  # the palm does not move with MFJ3
    fingers = _unit(knuckle - pivot)
    toward_palm = _unit((flexed - tip0) - np.dot(flexed - tip0, fingers) * fingers)
    # rows: the palm frame's axes -> the wrist joint's (x = y × z, right-handed)
    z_axis, y_axis = -fingers, -toward_palm
    rot = np.stack([np.cross(y_axis, z_axis), y_axis, z_axis])
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rot, -rot @ pivot
    return out


def hand_view_message(model: mujoco.MjModel) -> str:
    """The headset page's view of the retargeted hands while recording: ``{"type": "hand_view",
    "model": view_model of both palms and fingers, "palm": {side: body index}, "align": {side: 4×4
    rows, palm frame -> wrist joint frame}}``, JSON."""
    view = view_model(model, under=[PREFIX[s] + PALM_BODY for s in SIDES])
    index = {b["name"]: i for i, b in enumerate(view["bodies"])}
    return json.dumps({
        "type": "hand_view", "version": VIEW_VERSION, "model": view,
        "palm": {s: index[PREFIX[s] + PALM_BODY] for s in SIDES},
        "align": {s: palm_to_wrist_joint(model, s).tolist() for s in SIDES},
    }, separators=(",", ":"))  # fmt: skip
