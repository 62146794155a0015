"""Palm joint synthesis for WebXR's 25-joint hands (OpenXR defines the palm, WebXR omits it)."""

from __future__ import annotations

import numpy as np


def synthesize_palm(
    metacarpal_pos: np.ndarray, proximal_pos: np.ndarray, metacarpal_quat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """OpenXR's palm: the point midway between the middle metacarpal and middle proximal joints,
    with the middle metacarpal's orientation. Returns (position (3,), unit quaternion xyzw (4,)).
    """
    pos = 0.5 * (np.asarray(metacarpal_pos, dtype=np.float64) + np.asarray(proximal_pos, dtype=np.float64))
    quat = np.asarray(metacarpal_quat, dtype=np.float64)
    return pos, quat / np.linalg.norm(quat)
