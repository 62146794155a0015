"""Baseline rewards: PianoMime-style per-frame fingertip tracking toward the demonstrator."""

from __future__ import annotations

import math

import numpy as np


def gaussian_tolerance(
    x: np.ndarray, bound: float, margin: float, value_at_margin: float = 0.1
) -> np.ndarray:
    """1 for 0 <= x <= bound; beyond it a Gaussian in (x - bound)/margin that equals value_at_margin
    one margin past the bound: exp(-½ (s·(x - bound)/margin)²), s = √(-2 ln value_at_margin).

    The shape RoboPianist and PianoMime use for their tolerance rewards (our own implementation).
    """
    if margin <= 0 or not 0.0 < value_at_margin < 1.0:
        raise ValueError(f"need margin > 0 and 0 < value_at_margin < 1, got {margin}, {value_at_margin}")
    scale = math.sqrt(-2.0 * math.log(value_at_margin))
    excess = np.maximum(np.asarray(x, dtype=np.float64) - bound, 0.0) / margin
    return np.exp(-0.5 * (scale * excess) ** 2)


def fingertip_tracking_reward(
    fingertips: np.ndarray, demo_fingertips: np.ndarray, bound: float, margin: float, use_z: bool = False
) -> np.ndarray:
    """r^track: mean over the 10 fingers of gaussian_tolerance(‖p_tip - p_demo‖), per env.

    ``fingertips``, ``demo_fingertips``: (..., 2, 5, 3) world xyz. The distance is taken in the
    keyboard plane (xy) unless ``use_z`` (PianoMime's video demonstrations are 2D). Fingers whose
    demonstration is NaN (no target) are left out; an env with no target at all gets 0.
    """
    tips, demo = np.asarray(fingertips, dtype=np.float64), np.asarray(demo_fingertips, dtype=np.float64)
    if tips.shape != demo.shape or tips.shape[-3:] != (2, 5, 3):
        raise ValueError(f"fingertips {tips.shape} and demo {demo.shape} must both be (..., 2, 5, 3)")
    axes = 3 if use_z else 2
    dist = np.linalg.norm(tips[..., :axes] - demo[..., :axes], axis=-1)  # (..., 2, 5)
    valid = np.isfinite(dist)
    r = np.where(valid, gaussian_tolerance(np.where(valid, dist, 0.0), bound, margin), 0.0)
    count = valid.sum(axis=(-2, -1))
    return np.where(count > 0, r.sum(axis=(-2, -1)) / np.maximum(count, 1), 0.0).astype(np.float32)
