"""Axis conversions of tracking-space poses into REP-103 (x forward, y left, z up), as pure functions.

OpenXR and WebXR spaces are right-handed with +X right, +Y up and -Z forward. REP-103 is
x forward, y left, z up, so a position maps with the proper rotation

    OPENXR_TO_REP103 = [[ 0,  0, -1],     x_ros = -z_xr   (forward)
                        [-1,  0,  0],     y_ros = -x_xr   (left)
                        [ 0,  1,  0]]     z_ros =  y_xr   (up)          det = +1

Unity is left-handed with +X right, +Y up, +Z forward, so the map is a reflection

    UNITY_TO_REP103 = [[ 0, 0, 1],        x_ros =  z_u
                       [-1, 0, 0],        y_ros = -x_u
                       [ 0, 1, 0]]        z_ros =  y_u                  det = -1

An orientation (rotation matrix R_src of a joint frame in source axes) maps by the change of basis
R_ros = A R_src A^T, i.e. the joint-local axes are re-expressed with the same matrix A. For both
sources this gives each joint a REP-103-style local frame: +x along the bone toward the fingertip
(OpenXR's local -Z, Unity's local +Z), +z out of the back of the hand (local +Y), +y to the left.
Because A R A^T has det +1 even when det A = -1, Unity's left-handed rotations come out as proper
right-handed rotations.
"""

from __future__ import annotations

from typing import Final

import numpy as np

OPENXR_TO_REP103: Final[np.ndarray] = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
UNITY_TO_REP103: Final[np.ndarray] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

# Wire-format ``source`` value -> basis change matrix. WebXR shares OpenXR's axes.
SOURCE_AXES: Final[dict[str, np.ndarray]] = {
    "openxr": OPENXR_TO_REP103,
    "webxr": OPENXR_TO_REP103,
    "unity": UNITY_TO_REP103,
}


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) in (x, y, z, w) order -> rotation matrices (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - z * w)
    m[..., 0, 2] = 2 * (x * z + y * w)
    m[..., 1, 0] = 2 * (x * y + z * w)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - x * w)
    m[..., 2, 0] = 2 * (x * z - y * w)
    m[..., 2, 1] = 2 * (y * z + x * w)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) (x, y, z, w) with w >= 0.

    Picks, per matrix, the branch with the largest diagonal term so it is accurate for every rotation.
    """
    m = np.asarray(m, dtype=np.float64)
    r = m.reshape(-1, 3, 3)
    d0, d1, d2 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    # The four candidate quaternions, each scaled by 4 * (its largest component).
    cands = np.stack(
        [
            np.stack(
                [r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1], 1 + d0 + d1 + d2],
                1,
            ),
            np.stack(
                [1 + d0 - d1 - d2, r[:, 0, 1] + r[:, 1, 0], r[:, 0, 2] + r[:, 2, 0], r[:, 2, 1] - r[:, 1, 2]],
                1,
            ),
            np.stack(
                [r[:, 0, 1] + r[:, 1, 0], 1 - d0 + d1 - d2, r[:, 1, 2] + r[:, 2, 1], r[:, 0, 2] - r[:, 2, 0]],
                1,
            ),
            np.stack(
                [r[:, 0, 2] + r[:, 2, 0], r[:, 1, 2] + r[:, 2, 1], 1 - d0 - d1 + d2, r[:, 1, 0] - r[:, 0, 1]],
                1,
            ),
        ],
        axis=1,
    )
    best = np.argmax(np.stack([d0 + d1 + d2, d0, d1, d2], 1), axis=1)
    out = cands[np.arange(len(r)), best]
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    out[out[:, 3] < 0] *= -1.0
    return out.reshape(m.shape[:-2] + (4,))


def convert_positions(positions: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Positions (..., 3) in source axes -> REP-103: p_ros = A p_src."""
    return np.asarray(positions, dtype=np.float64) @ basis.T


def convert_orientations(quats: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Orientations (..., 4) xyzw in source axes -> REP-103: R_ros = A R_src A^T."""
    r = quat_to_matrix(quats)
    return matrix_to_quat(basis @ r @ basis.T)


def to_rep103(positions: np.ndarray, quats: np.ndarray, source: str) -> tuple[np.ndarray, np.ndarray]:
    """Convert joint positions (N, 3) and orientations (N, 4) of wire ``source`` into REP-103."""
    basis = SOURCE_AXES[source]
    return convert_positions(positions, basis), convert_orientations(quats, basis)


def from_rep103(positions: np.ndarray, quats: np.ndarray, source: str) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`to_rep103` (A is orthogonal, so its inverse is A^T): REP-103 -> ``source``."""
    basis = SOURCE_AXES[source].T
    return convert_positions(positions, basis), convert_orientations(quats, basis)
