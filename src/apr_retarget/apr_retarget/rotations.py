"""Rotation helpers (numpy, batched): safe arccos, axis-angle, intrinsic YXZ Euler, quaternions."""

from __future__ import annotations

import numpy as np


def safe_arccos(cosine: np.ndarray) -> np.ndarray:
    """arccos with its argument clipped to [-1, 1]: rounding cannot push |cos| past 1 into NaN."""
    return np.arccos(np.clip(cosine, -1.0, 1.0))


# Per-frame retargeting runs on tiny arrays, where numpy's cost is per call: these helpers use
# few, C-level calls (np.cross / np.stack / np.clip / .sum go through Python wrappers).
_ROLL1, _ROLL2 = np.array([1, 2, 0]), np.array([2, 0, 1])
_add_reduce = np.add.reduce


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products of (..., 3) vectors: a[yzx] b[zxy] - a[zxy] b[yzx]."""
    return a[..., _ROLL1] * b[..., _ROLL2] - a[..., _ROLL2] * b[..., _ROLL1]


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot products of (..., 3) vectors."""
    return _add_reduce(a * b, axis=-1)


def norm(v: np.ndarray) -> np.ndarray:
    """Euclidean norms of (..., 3) vectors."""
    return np.sqrt(_add_reduce(v * v, axis=-1))


def clip(x: np.ndarray, lo, hi) -> np.ndarray:
    """np.clip without its Python-level wrapper."""
    return np.minimum(np.maximum(x, lo), hi)


def unit(v: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Vectors (..., 3) scaled to unit length (zero vectors stay zero instead of NaN)."""
    return v / np.maximum(norm(v), eps)[..., None]


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Unsigned angle in [0, pi] between vectors (..., 3): arccos of the normalised dot product.

    Near 0 and pi arccos loses precision (d arccos / dx is infinite at +-1), so there the angle is
    taken from atan2(|a x b|, a . b), which is exact at both ends; both forms agree in between.
    """
    return np.arctan2(norm(cross(a, b)), dot(a, b))


def axis_angle_matrix(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation matrices (..., 3, 3) about a fixed unit ``axis`` (3,) by ``angle`` (...)."""
    axis = np.asarray(axis, dtype=np.float64)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    angle = np.asarray(angle, dtype=np.float64)[..., None, None]
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def _principal(a: np.ndarray, i: int, j: int, k: int) -> np.ndarray:
    """Rotation about principal axis k by a: the (i, j) block is [[c, -s], [s, c]]."""
    a = np.asarray(a, dtype=np.float64)
    m = np.zeros(a.shape + (9,))
    c, s = np.cos(a), np.sin(a)
    m[..., [3 * i + i, 3 * j + j]] = c[..., None]
    m[..., 3 * i + j] = -s
    m[..., 3 * j + i] = s
    m[..., 3 * k + k] = 1.0
    return m.reshape(a.shape + (3, 3))


def rot_x(a: np.ndarray) -> np.ndarray:
    """Rotation about x by ``a`` (batched)."""
    return _principal(a, 1, 2, 0)


def rot_y(a: np.ndarray) -> np.ndarray:
    """Rotation about y by ``a`` (batched)."""
    return _principal(a, 2, 0, 1)


def rot_z(a: np.ndarray) -> np.ndarray:
    """Rotation about z by ``a`` (batched)."""
    return _principal(a, 0, 1, 2)


def euler_yxz_to_matrix(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Intrinsic Y-X'-Z'' rotation: R = R_y(yaw) R_x(pitch) R_z(roll)."""
    return rot_y(yaw) @ rot_x(pitch) @ rot_z(roll)


def matrix_to_euler_yxz(r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intrinsic YXZ decomposition of rotations (..., 3, 3): (yaw, pitch, roll), the inverse of
    ``euler_yxz_to_matrix`` for |pitch| < pi/2.

    From R = R_y(a) R_x(b) R_z(c): R[1,2] = -sin b, R[0,2] = sin a cos b, R[2,2] = cos a cos b,
    R[1,0] = cos b sin c, R[1,1] = cos b cos c.
    """
    pitch = np.arcsin(clip(-r[..., 1, 2], -1.0, 1.0))
    yaw = np.arctan2(r[..., 0, 2], r[..., 2, 2])
    roll = np.arctan2(r[..., 1, 0], r[..., 1, 1])
    return yaw, pitch, roll


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) in ROS (x, y, z, w) order -> rotation matrices (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def matrix_to_quat_xyzw(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) (x, y, z, w), w >= 0, batched.

    Picks per matrix the numerically best of the four standard branches.
    """
    r = np.asarray(r, dtype=np.float64)
    flat = r.reshape(-1, 3, 3)
    m00, m11, m22 = flat[:, 0, 0], flat[:, 1, 1], flat[:, 2, 2]
    cands = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    branch = np.argmax(cands, axis=-1)
    s = 2.0 * np.sqrt(np.maximum(cands[np.arange(len(flat)), branch], 1e-300))
    d = flat
    q = np.empty((len(flat), 4))
    for b, (w, x, y, z) in enumerate(
        [
            (
                s / 4,
                (d[:, 2, 1] - d[:, 1, 2]) / s,
                (d[:, 0, 2] - d[:, 2, 0]) / s,
                (d[:, 1, 0] - d[:, 0, 1]) / s,
            ),
            (
                (d[:, 2, 1] - d[:, 1, 2]) / s,
                s / 4,
                (d[:, 0, 1] + d[:, 1, 0]) / s,
                (d[:, 0, 2] + d[:, 2, 0]) / s,
            ),
            (
                (d[:, 0, 2] - d[:, 2, 0]) / s,
                (d[:, 0, 1] + d[:, 1, 0]) / s,
                s / 4,
                (d[:, 1, 2] + d[:, 2, 1]) / s,
            ),
            (
                (d[:, 1, 0] - d[:, 0, 1]) / s,
                (d[:, 0, 2] + d[:, 2, 0]) / s,
                (d[:, 1, 2] + d[:, 2, 1]) / s,
                s / 4,
            ),
        ]
    ):
        sel = branch == b
        q[sel] = np.stack([x, y, z, w], -1)[sel]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q.reshape(r.shape[:-2] + (4,))
