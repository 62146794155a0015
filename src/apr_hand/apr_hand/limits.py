"""Shadow Hand joint limits read from the compiled MJCF (the one source of truth shared with apr_sim)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from apr_hand.model import hands_model
from apr_hand.spec import HAND_JOINTS, Side, prefixed


@lru_cache(maxsize=4)
def _limits(side: Side) -> np.ndarray:
    model = hands_model()
    ids = [model.joint(n).id for n in prefixed(side, HAND_JOINTS)]
    lim = np.array(model.jnt_range[ids], dtype=np.float64)
    lim.setflags(write=False)
    return lim


def hand_joint_limits(side: Side) -> np.ndarray:
    """(24, 2) [lower, upper] radians of the 24 HAND_JOINTS of ``side``, from ``hands_model()``."""
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    return _limits(side)


def clamp_to_limits(q: np.ndarray, side: Side) -> np.ndarray:
    """Clip (..., 24) joint angles into the MJCF ranges of ``side``."""
    lim = hand_joint_limits(side)
    return np.minimum(np.maximum(q, lim[:, 0]), lim[:, 1])


AT_LIMIT_TOLERANCE = 1e-6
"""rad: "on the limit". The clamp and the thumb split put frames exactly there."""


def limit_sides(unclamped: np.ndarray, side: Side) -> np.ndarray:
    """(..., 24) int8 of unclamped angles: -1 at or past the lower limit, +1 at or past the upper,
    0 inside. This is the test behind ``limit_audit`` and the headset page's limit tint."""
    lim = hand_joint_limits(side)
    q = np.asarray(unclamped, dtype=np.float64)
    out = np.zeros(q.shape, dtype=np.int8)
    out[q <= lim[:, 0] + AT_LIMIT_TOLERANCE] = -1
    out[q >= lim[:, 1] - AT_LIMIT_TOLERANCE] = 1
    return out
