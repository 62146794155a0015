"""Batched forward kinematics of one Shadow Hand of ``hands_model()`` in numpy (T poses at once)."""

from __future__ import annotations

from functools import lru_cache

import mujoco
import numpy as np

from apr_hand.model import hands_model
from apr_hand.spec import FINGERTIP_SITES, HAND_JOINTS, PREFIX, WRIST_SITE, Side


def _quat_wxyz_matrix(q: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=np.float64))
    return m.reshape(3, 3)


class HandKinematics:
    """Site positions of one hand as a function of its 24 joint angles, vectorised over poses.

    Reproduces ``mj_kinematics`` (body pos/quat, hinge about jnt_pos/jnt_axis, site offsets) for the
    bodies on the paths to the requested sites, with the forearm slides at 0 (the hand at its mount).
    Translations of the mount cancel in the heights z_tip - z_wrist.
    """

    def __init__(self, side: Side, sites: tuple[str, ...], model: mujoco.MjModel | None = None) -> None:
        model = hands_model() if model is None else model
        p = PREFIX[side]
        self.site_ids = [model.site(p + s).id for s in sites]
        q_index = {model.joint(p + j).id: i for i, j in enumerate(HAND_JOINTS)}
        needed: set[int] = set()
        for sid in self.site_ids:
            b = int(model.site_bodyid[sid])
            while b != 0:
                needed.add(b)
                b = int(model.body_parentid[b])
        self.bodies = sorted(needed)  # MuJoCo numbers parents before children
        self.parent = {b: int(model.body_parentid[b]) for b in self.bodies}
        self.body_pos = {b: model.body_pos[b].copy() for b in self.bodies}
        self.body_rot = {b: _quat_wxyz_matrix(model.body_quat[b]) for b in self.bodies}
        self.joints: dict[int, list[tuple[int, np.ndarray, np.ndarray, float]]] = {b: [] for b in self.bodies}
        for j in range(model.njnt):
            b = int(model.jnt_bodyid[j])
            if b in needed and j in q_index:
                if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                    raise ValueError(f"joint {model.joint(j).name} is not a hinge")
                qpos0 = float(model.qpos0[model.jnt_qposadr[j]])
                self.joints[b].append((q_index[j], model.jnt_pos[j].copy(), model.jnt_axis[j].copy(), qpos0))
            # Forearm slides sit at 0 = their qpos0: they contribute no offset.
        self.site_body = [int(model.site_bodyid[s]) for s in self.site_ids]
        self.site_pos = np.array([model.site_pos[s] for s in self.site_ids])

    def site_positions(self, q24: np.ndarray) -> np.ndarray:
        """(T, 24) HAND_JOINTS angles -> (T, n_sites, 3) world positions of the sites."""
        q = np.atleast_2d(np.asarray(q24, dtype=np.float64))
        t = q.shape[0]
        # Rotations are kept as (T*3, 3) stacks so that every product with a constant matrix is one
        # 2-D matmul; a hinge is Rodrigues applied on the right: R <- R + sin(q) R K + (1 - cos q) R K^2.
        pos = {0: np.zeros((t, 3))}
        rot = {0: np.tile(np.eye(3), (t, 1))}
        for b in self.bodies:
            pp, pr = pos[self.parent[b]], rot[self.parent[b]]
            x = pp + (pr @ self.body_pos[b]).reshape(t, 3)
            r = pr @ self.body_rot[b]
            for qi, jpos, axis, q0 in self.joints[b]:
                anchor = x + (r @ jpos).reshape(t, 3)
                k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
                angle = q[:, qi] - q0
                s = np.repeat(np.sin(angle), 3)[:, None]
                c = np.repeat(1.0 - np.cos(angle), 3)[:, None]
                r = r + s * (r @ k) + c * (r @ (k @ k))
                x = anchor - (r @ jpos).reshape(t, 3)
            pos[b], rot[b] = x, r
        return np.stack(
            [
                pos[b] + (rot[b] @ sp).reshape(t, 3)
                for b, sp in zip(self.site_body, self.site_pos, strict=True)
            ],
            axis=1,
        )


@lru_cache(maxsize=2)
def fingertip_kinematics(side: Side) -> HandKinematics:
    """Cached FK of the 5 fingertip sites (thumb..little) and then the wrist site of ``side``."""
    return HandKinematics(side, FINGERTIP_SITES + (WRIST_SITE,))
