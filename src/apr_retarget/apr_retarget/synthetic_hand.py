"""An analytic human hand: OpenXR skeletons (26 joints) from known joint angles, for tests and demos.

Built in the canonical palm frame of a right hand (x thumb side, y dorsal, z distal, wrist at the
origin), so that its rest pose's palm frame is the identity. A left hand is the mirror image
(x -> -x). ``HumanPose`` angles are anatomical, not Shadow joints: the retargeter must recover the
long-finger flexions and wrist yaw/pitch exactly, and turn the thumb motions into Shadow motions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from apr_hand.openxr import JOINT_INDEX, LONG_FINGERS, NUM_JOINTS
from apr_hand.spec import Side

from apr_retarget.rotations import axis_angle_matrix, cross, euler_yxz_to_matrix, matrix_to_quat_xyzw, unit

# Rest geometry (metres): metacarpal base and knuckle (proximal joint) of each long finger,
# phalanx lengths (proximal, intermediate, distal). Middle finger on the z axis, index/ring
# knuckles level with each other, so the rest palm frame is exactly the identity.
_METACARPAL = {"index": (0.021, 0.0, 0.012), "middle": (0.0, 0.0, 0.012), "ring": (-0.018, 0.0, 0.012),
               "little": (-0.032, -0.002, 0.010)}  # fmt: skip
_KNUCKLE = {"index": (0.022, 0.0, 0.092), "middle": (0.0, 0.0, 0.096), "ring": (-0.018, 0.0, 0.092),
            "little": (-0.036, -0.004, 0.082)}  # fmt: skip
_PHALANX = {"index": (0.040, 0.024, 0.020), "middle": (0.044, 0.028, 0.022),
            "ring": (0.041, 0.026, 0.021), "little": (0.032, 0.019, 0.018)}  # fmt: skip
_THUMB_CMC = np.array([0.022, -0.012, 0.018])
_THUMB_LENGTHS = (0.045, 0.032, 0.027)  # metacarpal, proximal, distal
_THUMB_REST = unit(np.array([0.55, -0.35, 0.75]))  # metacarpal direction, relaxed thumb
_THUMB_CURL_TOWARD = unit(np.array([-1.0, -0.5, 0.0]))  # curl bends toward the palm / little finger


@dataclass
class HumanPose:
    """Anatomical angles (rad) of one hand; arrays broadcast over frames."""

    flexion: np.ndarray = field(default_factory=lambda: np.zeros((4, 3)))  # (..., 4, 3) MCP/PIP/DIP
    wrist: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (..., 3) yaw, pitch, roll (YXZ)
    thumb_spread: np.ndarray | float = 0.0  # radial abduction: metacarpal away from the index, in-plane
    thumb_oppose: np.ndarray | float = 0.0  # palmar abduction + swing across the palm
    thumb_curl: np.ndarray = field(default_factory=lambda: np.zeros(2))  # (..., 2) MCP, IP flexion


def _rotate(axis: np.ndarray, angle: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (T, 3) about per-frame unit axes (T, 3) by angles (T,)."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return v * c + cross(axis, v) * s + axis * np.einsum("ti,ti->t", axis, v)[:, None] * (1 - c)


def canonical_skeleton(pose: HumanPose, frames: int) -> np.ndarray:
    """(T, 26, 3) joint positions of a right hand in its canonical frame, wrist rotation applied."""
    t = frames
    flex = np.broadcast_to(np.asarray(pose.flexion, dtype=np.float64), (t, 4, 3))
    p = np.zeros((t, NUM_JOINTS, 3))
    y = np.array([0.0, 1.0, 0.0])
    for k, f in enumerate(LONG_FINGERS):
        base, knuckle = np.array(_METACARPAL[f]), np.array(_KNUCKLE[f])
        d0 = unit(knuckle - base)
        axis = np.broadcast_to(unit(cross(y, d0)), (t, 3))  # flexion moves toward -y (palmar)
        p[:, JOINT_INDEX[f"{f}_metacarpal"]] = base
        p[:, JOINT_INDEX[f"{f}_proximal"]] = knuckle
        point, cum = np.broadcast_to(knuckle, (t, 3)), np.zeros(t)
        for seg, name in enumerate(("intermediate", "distal", "tip")):
            cum = cum + flex[:, k, seg]
            point = point + _PHALANX[f][seg] * _rotate(axis, cum, np.broadcast_to(d0, (t, 3)))
            p[:, JOINT_INDEX[f"{f}_{name}"]] = point
    mid_meta, mid_prox = np.array(_METACARPAL["middle"]), np.array(_KNUCKLE["middle"])
    p[:, JOINT_INDEX["palm"]] = 0.5 * (mid_meta + mid_prox)
    p[:, JOINT_INDEX["wrist"]] = 0.0

    spread = np.broadcast_to(np.asarray(pose.thumb_spread, dtype=np.float64), (t,))
    oppose = np.broadcast_to(np.asarray(pose.thumb_oppose, dtype=np.float64), (t,))
    curl = np.broadcast_to(np.asarray(pose.thumb_curl, dtype=np.float64), (t, 2))
    d = _rotate(np.broadcast_to(y, (t, 3)), spread, np.broadcast_to(_THUMB_REST, (t, 3)))
    palmar_axis = unit(cross(d, -y[None]))  # rotating about it moves d toward -y
    d = _rotate(palmar_axis, oppose, d)
    d = _rotate(np.broadcast_to(y, (t, 3)), -0.5 * oppose, d)  # opposition also swings across
    curl_axis = unit(cross(d, np.broadcast_to(_THUMB_CURL_TOWARD, (t, 3))))
    b1 = _rotate(curl_axis, curl[:, 0], d)
    b2 = _rotate(curl_axis, curl[:, 0] + curl[:, 1], d)
    cmc = np.broadcast_to(_THUMB_CMC, (t, 3))
    p[:, JOINT_INDEX["thumb_metacarpal"]] = cmc
    p[:, JOINT_INDEX["thumb_proximal"]] = cmc + _THUMB_LENGTHS[0] * d
    p[:, JOINT_INDEX["thumb_distal"]] = p[:, JOINT_INDEX["thumb_proximal"]] + _THUMB_LENGTHS[1] * b1
    p[:, JOINT_INDEX["thumb_tip"]] = p[:, JOINT_INDEX["thumb_distal"]] + _THUMB_LENGTHS[2] * b2

    wrist = np.broadcast_to(np.asarray(pose.wrist, dtype=np.float64), (t, 3))
    r = euler_yxz_to_matrix(wrist[:, 0], wrist[:, 1], wrist[:, 2])
    return np.einsum("tij,tkj->tki", r, p)


def human_skeleton(
    pose: HumanPose,
    frames: int,
    side: Side = "right",
    rotation: np.ndarray | None = None,
    translation: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """World joint positions (T, 26, 3) and orientations (T, 26, 4, xyzw) of a hand in ``pose``.

    ``rotation`` (3, 3) / ``translation`` (3,) place the canonical frame in the world; a left hand
    is the x-mirror of the right one. Orientations are the palm frame's for every joint (a stand-in:
    the retargeter uses positions only).
    """
    p = canonical_skeleton(pose, frames)
    mirror = np.diag([-1.0, 1.0, 1.0]) if side == "left" else np.eye(3)
    rot = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    trans = np.zeros(3) if translation is None else np.asarray(translation, dtype=np.float64)
    world = p @ (rot @ mirror).T + trans
    wrist = np.broadcast_to(np.asarray(pose.wrist, dtype=np.float64), (frames, 3))
    palm_rot = rot @ euler_yxz_to_matrix(wrist[:, 0], wrist[:, 1], wrist[:, 2])
    if side == "left":  # a proper rotation for the mirrored hand: flip its local x as well
        palm_rot = rot @ mirror @ euler_yxz_to_matrix(wrist[:, 0], wrist[:, 1], wrist[:, 2]) @ mirror
    quat = np.repeat(matrix_to_quat_xyzw(palm_rot)[:, None], NUM_JOINTS, axis=1)
    return world, quat


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random proper rotation (3, 3)."""
    axis = unit(rng.normal(size=3))
    return axis_angle_matrix(axis, rng.uniform(-np.pi, np.pi))
