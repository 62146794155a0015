"""The 41-d APR posture features Phi(s) per hand and the 82-d transitions (paper, Eq. feature_vector).

Phi = [q_bar (18), qdot_bar (18), z_bar (5)] over FEATURE_JOINTS (WRJ2, WRJ1, FF/MF/RF/LF J3 J2 J1,
THJ5 THJ3 THJ2 THJ1; abduction joints excluded) with
    q_bar_i    = (q_i - q_i_min) / (q_i_max - q_i_min)        MJCF limits of the joint
    qdot_bar_i = clip(qdot_i / V_MAX, -1, 1)
    z_bar_k    = clip((z_k_tip - z_wrist) / 0.1, -1, 1)        world heights, FK of hands_model()
One module for the reference dataset, the environment and evaluation, so that expert and policy
features come from the same functions.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, Final

import numpy as np

from apr_hand.kinematics import fingertip_kinematics
from apr_hand.limits import hand_joint_limits
from apr_hand.spec import (
    FEATURE_DIM,
    FEATURE_JOINTS,
    HAND_JOINTS,
    NUM_FEATURE_JOINTS,
    Side,
)

# v2: causal backward-difference velocities (v1: central differences of the reference only).
FEATURE_VERSION: Final[str] = "apr-features-v2"
# Angular-velocity scale (rad/s). A full flexion range (~1.6 rad) crossed in 0.16 s (about three
# 20 Hz control steps) saturates: fast piano keystrokes (~0.1-0.3 rad per 50 ms step, 2-6 rad/s)
# stay in the linear part, while velocity spikes from tracking glitches are clipped.
V_MAX: Final[float] = 10.0
HEIGHT_SCALE: Final[float] = 0.1  # m, the paper's fingertip-height normaliser
# Index slices of Phi.
Q_SLICE: Final[slice] = slice(0, NUM_FEATURE_JOINTS)
QDOT_SLICE: Final[slice] = slice(NUM_FEATURE_JOINTS, 2 * NUM_FEATURE_JOINTS)
Z_SLICE: Final[slice] = slice(2 * NUM_FEATURE_JOINTS, FEATURE_DIM)
# Positions of FEATURE_JOINTS inside HAND_JOINTS (24).
FEATURE_JOINT_INDEX: Final[np.ndarray] = np.array([HAND_JOINTS.index(j) for j in FEATURE_JOINTS])


@lru_cache(maxsize=2)
def _feature_limits(side: Side) -> np.ndarray:
    lim = np.array(hand_joint_limits(side)[FEATURE_JOINT_INDEX])
    lim.setflags(write=False)
    return lim


def feature_joint_limits(side: Side = "right") -> np.ndarray:
    """(18, 2) [min, max] of FEATURE_JOINTS from the hand's MJCF (left and right are equal)."""
    return _feature_limits(side)


def normalize_joint_angles(q18: np.ndarray, limits: np.ndarray | None = None) -> np.ndarray:
    """q_bar = (q - q_min) / (q_max - q_min) (paper, Table I); in [0, 1] for q within the limits."""
    lim = feature_joint_limits() if limits is None else limits
    return (np.asarray(q18) - lim[:, 0]) / (lim[:, 1] - lim[:, 0])


def write_features(out: Any, q18: Any, qdot18: Any, tip_heights5: Any, lo: Any, span: Any) -> Any:
    """Phi(s) = [q_bar, qdot_bar, z_bar] written into ``out`` (..., 41) and returned: the one
    definition of Table I's normalisation for every caller.

    ``q18``/``qdot18`` (..., 18), ``tip_heights5`` (..., 5); ``lo``/``span`` (18,): q_min and
    q_max − q_min of FEATURE_JOINTS. numpy arrays (the dataset, the CPU env) or torch tensors (the
    Warp env's worlds): written with slicing, arithmetic and ``.clip`` only, which both have, so
    one expression serves both; values are cast to ``out``'s dtype (float32).
    """
    out[..., Q_SLICE] = (q18 - lo) / span
    out[..., QDOT_SLICE] = (qdot18 / V_MAX).clip(-1.0, 1.0)
    out[..., Z_SLICE] = (tip_heights5 / HEIGHT_SCALE).clip(-1.0, 1.0)
    return out


def apr_features(q18: np.ndarray, qdot18: np.ndarray, tip_heights5: np.ndarray) -> np.ndarray:
    """Phi(s) = [q_bar, qdot_bar, z_bar] (..., 41) float32 (paper, Eq. feature_vector).

    ``q18``/``qdot18``: FEATURE_JOINTS angles (rad) and velocities (rad/s), (..., 18);
    ``tip_heights5``: z_tip - z_wrist (m) of thumb..little, (..., 5) (see ``fingertip_heights``).
    """
    q18, qdot18, tip_heights5 = np.asarray(q18), np.asarray(qdot18), np.asarray(tip_heights5)
    if q18.shape[-1] != NUM_FEATURE_JOINTS or qdot18.shape[-1] != NUM_FEATURE_JOINTS:
        raise ValueError(f"q18/qdot18 must end in {NUM_FEATURE_JOINTS}, got {q18.shape} / {qdot18.shape}")
    if tip_heights5.shape[-1] != 5:
        raise ValueError(f"tip_heights5 must end in 5 (thumb..little), got {tip_heights5.shape}")
    shape = np.broadcast_shapes(q18.shape[:-1], qdot18.shape[:-1], tip_heights5.shape[:-1])
    lo, span = _limit_offsets()
    return write_features(np.empty(shape + (FEATURE_DIM,), np.float32), q18, qdot18, tip_heights5, lo, span)


@lru_cache(maxsize=1)
def _limit_offsets() -> tuple[np.ndarray, np.ndarray]:
    """(q_min, q_max − q_min) of FEATURE_JOINTS, float64 (18,) each."""
    lim = feature_joint_limits()
    lo, span = lim[:, 0].copy(), lim[:, 1] - lim[:, 0]
    lo.setflags(write=False)
    span.setflags(write=False)
    return lo, span


def fingertip_heights(side: Side, q24: np.ndarray) -> np.ndarray:
    """(T, 24) HAND_JOINTS angles -> (T, 5) z_tip - z_wrist (m), thumb..little, world z.

    Batched FK of ``hands_model()`` (the sim's model; the hand at its mount orientation, so "up" is
    the piano's up), equal to ``mj_kinematics`` site positions.
    """
    sites = fingertip_kinematics(side).site_positions(q24)  # (T, 6, 3): 5 tips + wrist
    return sites[:, :5, 2] - sites[:, 5:, 2]


def joint_velocities(q: np.ndarray, dt: float) -> np.ndarray:
    """Backward-difference velocities (T, n) of a uniformly sampled segment: v_t = (q_t - q_t-1)/dt,
    v_0 = 0.

    Causal on purpose: the environment computes the same Φ online, step by step
    (``FeatureStream``), so reference and policy features come from one estimator. Episodes start
    at rest (v_0 = 0 is exact there); a reference segment's first frame gets 0 too.
    """
    q = np.asarray(q, dtype=np.float64)
    v = np.zeros_like(q)
    if len(q) >= 2:
        v[1:] = (q[1:] - q[:-1]) / dt
    return v


def hand_features(side: Side, q24: np.ndarray, dt: float) -> np.ndarray:
    """One contiguous, uniformly sampled trajectory (T, 24) of one hand -> Phi (T, 41) float32."""
    q24 = np.atleast_2d(np.asarray(q24, dtype=np.float64))
    q18 = q24[:, FEATURE_JOINT_INDEX]
    return apr_features(q18, joint_velocities(q18, dt), fingertip_heights(side, q24))


class FeatureStream:
    """Φ of both hands computed online from joint positions, identical to ``hand_features``: the
    one stream for the CPU env (numpy, one env) and the Warp env (torch, a batch of worlds).

    ``reset(q)`` takes the first frame (..., 2, 24) (left, right) and returns its Φ (..., 2, 41)
    with zero velocity; each ``push(q)`` returns the next frame's Φ with the backward difference
    over ``dt``. ``heights`` (..., 2, 5), z_tip − z_wrist, may be passed in by a simulator that
    already has the site positions of this very configuration (the same FK, to 1e-12 m; numpy's
    ``fingertip_heights`` otherwise). ``like`` None: numpy; a torch tensor: tensors on its device,
    made through its own methods (this bottom layer never imports torch). ``reset(q, heights,
    rows)`` with ``rows`` (B,) bool restarts only those worlds of a batch; the returned Φ is every
    world's first-frame Φ.
    """

    def __init__(self, dt: float, like: Any = None):
        self.dt = float(dt)
        lo, span = _limit_offsets()
        self._tensors = like is not None
        if not self._tensors:
            self._lo, self._span, self._index = lo, span, FEATURE_JOINT_INDEX
        else:  # torch, without importing it here: tensors made through ``like``'s own methods
            self._lo, self._span = (like.new_tensor(np.array(x)).double() for x in (lo, span))
            self._index = like.new_tensor(FEATURE_JOINT_INDEX.tolist()).long()
            self._float32 = self._lo.float()  # a float32 tensor on the device, for new outputs
        self._prev: Any = None

    def _feature_joints(self, q24: Any) -> Any:
        """FEATURE_JOINTS (..., 2, 18) of ``q24`` as float64 (a new array: indexing copies)."""
        if not self._tensors:
            q24 = np.asarray(q24, dtype=np.float64)
            return (q24.reshape(2, -1) if q24.ndim == 1 else q24)[..., self._index]
        return q24[..., self._index].double()

    def _phi(self, q24: Any, q18: Any, qdot18: Any, heights: Any) -> Any:
        if not self._tensors:
            if heights is None:
                q24 = np.asarray(q24, dtype=np.float64).reshape(2, -1)
                heights = np.stack(
                    [fingertip_heights(s, q24[i : i + 1])[0] for i, s in enumerate(("left", "right"))]
                )
            out = np.empty(q18.shape[:-1] + (FEATURE_DIM,), np.float32)
        else:
            out = self._float32.new_empty(tuple(q18.shape[:-1]) + (FEATURE_DIM,))
        return write_features(out, q18, qdot18, heights, self._lo, self._span)

    def reset(self, q24: Any, heights: Any = None, rows: Any = None) -> Any:
        q18 = self._feature_joints(q24)
        if self._prev is None or rows is None:
            self._prev = q18
        else:  # a new array, not in place: torch refuses in-place writes to inference-mode tensors
            prev = self._prev.clone() if self._tensors else self._prev.copy()
            prev[rows] = q18[rows]
            self._prev = prev
        return self._phi(q24, q18, q18 - q18, heights)  # x − x = +0.0: zero velocity

    def push(self, q24: Any, heights: Any = None) -> Any:
        if self._prev is None:
            raise RuntimeError("FeatureStream.push before reset")
        q18 = self._feature_joints(q24)
        qdot = (q18 - self._prev) / self.dt
        self._prev = q18
        return self._phi(q24, q18, qdot, heights)


def transitions(phi: np.ndarray) -> np.ndarray:
    """Phi (T, 41) of one contiguous segment -> (T-1, 82) pairs [Phi(s_t), Phi(s_t+1)] (Eq. dataset)."""
    phi = np.asarray(phi, dtype=np.float32)
    if phi.ndim != 2 or phi.shape[1] != FEATURE_DIM:
        raise ValueError(f"phi must have shape (T, {FEATURE_DIM}), got {phi.shape}")
    return np.concatenate([phi[:-1], phi[1:]], axis=1)
