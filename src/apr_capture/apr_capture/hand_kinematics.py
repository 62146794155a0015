"""A kinematic human hand (OpenXR's 26 joints) posed by per-finger flexion angles.

Used by the synthetic capture. Bone lengths are typical adult values; long fingers flex at MCP
and PIP with the DIP coupled to the PIP (DIP = 2/3 PIP, the classic human tendon coupling);
the thumb flexes at CMC, MCP and IP and abducts at the CMC.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
from apr_hand.openxr import JOINT_INDEX, LONG_FINGERS, NUM_JOINTS, PALM, WRIST

from .axes import matrix_to_quat

DIP_PIP_RATIO: Final[float] = 2.0 / 3.0
# Hand-local frame: u toward the thumb side, n out of the back of the hand, f toward the fingers.
# Metacarpal base (u, f) at the wrist, knuckle (u, f), phalanx lengths (proximal, intermediate, distal).
_LONG: Final[dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float, float]]]] = {
    "index": ((0.018, 0.004), (0.030, 0.070), (0.040, 0.023, 0.020)),
    "middle": ((0.005, 0.004), (0.009, 0.068), (0.045, 0.027, 0.021)),
    "ring": ((-0.008, 0.004), (-0.011, 0.062), (0.042, 0.026, 0.020)),
    "little": ((-0.018, 0.004), (-0.029, 0.055), (0.033, 0.018, 0.018)),
}
_THUMB_BASE: Final[np.ndarray] = np.array([0.022, -0.012, 0.012])  # (u, n, f)
_THUMB_LENGTHS: Final[tuple[float, float, float, float]] = (0.045, 0.032, 0.026, 0.0)  # mc, prox, distal
_RADII: Final[dict[str, float]] = {"metacarpal": 0.011, "proximal": 0.010, "intermediate": 0.009}


@dataclass(frozen=True)
class HandPose:
    """Joint angles (radians) of one hand; flexion bends toward the palm."""

    mcp: np.ndarray
    """(4,) MCP flexion of index, middle, ring, little."""
    pip: np.ndarray
    """(4,) PIP flexion (the DIP follows as DIP_PIP_RATIO * PIP)."""
    abduction: np.ndarray
    """(4,) MCP spread, positive away from the middle finger's axis toward the thumb."""
    thumb: np.ndarray
    """(4,) thumb CMC flexion, CMC abduction, MCP flexion, IP flexion."""


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3-vector cross product (np.cross is ~10x slower on single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation matrix about a unit axis."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def _frame(bone: np.ndarray, dorsal: np.ndarray) -> np.ndarray:
    """OpenXR joint axes as a rotation (columns X, Y, Z): -Z along the bone, +Y dorsal."""
    z = -bone / np.linalg.norm(bone)
    y = dorsal - np.dot(dorsal, z) * z
    y /= np.linalg.norm(y)
    return np.stack([_cross(y, z), y, z], axis=1)


def hand_joints_local(pose: HandPose) -> tuple[np.ndarray, np.ndarray]:
    """Positions (26, 3) and joint frames (26, 3, 3), hand-local (u, n, f) coordinates, wrist at 0."""
    u, n, f = np.eye(3)
    pos = np.zeros((NUM_JOINTS, 3))
    rot = np.zeros((NUM_JOINTS, 3, 3))
    rot[WRIST] = _frame(f, n)
    for i, finger in enumerate(LONG_FINGERS):
        (bu, bf), (ku, kf), lengths = _LONG[finger]
        base, knuckle = bu * u + bf * f, ku * u + kf * f
        names = [f"{finger}_{s}" for s in ("metacarpal", "proximal", "intermediate", "distal", "tip")]
        idx = [JOINT_INDEX[s] for s in names]
        pos[idx[0]], pos[idx[1]] = base, knuckle
        rot[idx[0]] = _frame(knuckle - base, n)
        # Finger plane: the metacarpal direction spread by the abduction about the dorsal axis.
        d0 = _rot(n, pose.abduction[i]) @ ((knuckle - base) / np.linalg.norm(knuckle - base))
        lateral = _cross(n, d0)  # flexion axis; rotating d0 about it by +angle bends toward -n
        flex = np.cumsum([pose.mcp[i], pose.pip[i], DIP_PIP_RATIO * pose.pip[i]])
        p = knuckle
        for k, (length, phi) in enumerate(zip(lengths, flex, strict=True)):
            r = _rot(lateral, phi)
            bone, dorsal = r @ d0, r @ n
            rot[idx[k + 1]] = _frame(bone, dorsal)
            p = p + length * bone
            pos[idx[k + 2]] = p
        rot[idx[4]] = rot[idx[3]]
    # Thumb: the CMC points forward, toward the thumb side and slightly palmar; it flexes across the palm.
    cmc_flex, cmc_abd, mcp_flex, ip_flex = pose.thumb
    d0 = _rot(f, -0.5) @ (_rot(n, 0.7 + cmc_abd) @ f)
    flex_axis = _cross(d0, -n - 0.5 * u)  # flexion carries the thumb palmar and across the palm
    flex_axis /= np.linalg.norm(flex_axis)
    names = [JOINT_INDEX[f"thumb_{s}"] for s in ("metacarpal", "proximal", "distal", "tip")]
    p = _THUMB_BASE @ np.eye(3)
    dorsal0 = _cross(flex_axis, d0)
    for k, phi in enumerate(np.cumsum([cmc_flex, mcp_flex, ip_flex])):
        r = _rot(flex_axis, phi)
        pos[names[k]] = p
        rot[names[k]] = _frame(r @ d0, r @ dorsal0)
        p = p + _THUMB_LENGTHS[k] * (r @ d0)
    pos[names[3]], rot[names[3]] = p, rot[names[2]]
    mc, px = JOINT_INDEX["middle_metacarpal"], JOINT_INDEX["middle_proximal"]
    pos[PALM], rot[PALM] = 0.5 * (pos[mc] + pos[px]), rot[mc]
    return pos, rot


def joint_radii() -> np.ndarray:
    """(26,) typical joint radii in metres (tips and distal joints thinner)."""
    radii = np.full(NUM_JOINTS, 0.008)
    for name, i in JOINT_INDEX.items():
        part = name.split("_")[-1]
        radii[i] = _RADII.get(part, 0.0075 if part == "distal" else 0.007 if part == "tip" else 0.02)
    return radii


def pose_in_world(
    pose: HandPose, side: str, wrist_pos: np.ndarray, pitch: float, yaw: float, roll: float
) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions (26, 3) and quaternions (26, 4) xyzw in OpenXR axes (+Y up, -Z forward),
    palm down over a keyboard in front of the user. ``pitch`` > 0 lifts the fingers (extension)."""
    local_pos, local_rot = hand_joints_local(pose)
    thumb_side = np.array([-1.0, 0.0, 0.0]) if side == "right" else np.array([1.0, 0.0, 0.0])
    basis = np.stack([thumb_side, [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]], axis=1)  # (u, n, f) -> world
    wrist = _rot(np.array([0.0, 1.0, 0.0]), yaw) @ _rot(np.array([1.0, 0.0, 0.0]), -pitch)
    wrist = wrist @ _rot(np.array([0.0, 0.0, 1.0]), roll)
    m = basis @ wrist
    pos = wrist_pos + local_pos @ m.T
    rots = np.einsum("ij,njk->nik", m, local_rot)
    # A mirrored basis (left hand) flips the frames' handedness: rebuild X = Y x Z to stay in SO(3).
    rots[:, :, 0] = np.cross(rots[:, :, 1], rots[:, :, 2])
    return pos, matrix_to_quat(rots)
