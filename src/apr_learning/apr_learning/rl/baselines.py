"""Baseline rewards: PianoMime-style per-frame fingertip tracking toward the demonstrator.

Torch, so the host rollout (``collect.py``, arrays from the env workers) and the device rollout
(``collect_device.py``, tensors of the batched worlds) run the same code.
"""

from __future__ import annotations

import math

import torch


def gaussian_tolerance(
    x: torch.Tensor, bound: float, margin: float, value_at_margin: float = 0.1
) -> torch.Tensor:
    """1 for 0 <= x <= bound; beyond it a Gaussian in (x - bound)/margin that equals value_at_margin
    one margin past the bound: exp(-½ (s·(x - bound)/margin)²), s = √(-2 ln value_at_margin).

    The shape RoboPianist and PianoMime use for their tolerance rewards (our own implementation).
    """
    if margin <= 0 or not 0.0 < value_at_margin < 1.0:
        raise ValueError(f"need margin > 0 and 0 < value_at_margin < 1, got {margin}, {value_at_margin}")
    scale = math.sqrt(-2.0 * math.log(value_at_margin))
    excess = torch.clamp(torch.as_tensor(x) - bound, min=0.0) / margin
    return torch.exp(-0.5 * (scale * excess) ** 2)


def fingertip_tracking_reward(
    fingertips: torch.Tensor, demo_fingertips: torch.Tensor, bound: float, margin: float, use_z: bool = False
) -> torch.Tensor:
    """r^track: mean over the 10 fingers of gaussian_tolerance(‖p_tip - p_demo‖), per env, float32.

    ``fingertips``, ``demo_fingertips``: (..., 2, 5, 3) world xyz (tensors, or arrays: read as
    float64). The distance is taken in the keyboard plane (xy) unless ``use_z`` (PianoMime's video
    demonstrations are 2D). Fingers whose demonstration is NaN (no target) are left out; an env with
    no target at all gets 0.
    """
    tips, demo = torch.as_tensor(fingertips), torch.as_tensor(demo_fingertips)
    if tips.shape != demo.shape or tuple(tips.shape[-3:]) != (2, 5, 3):
        raise ValueError(
            f"fingertips {tuple(tips.shape)} and demo {tuple(demo.shape)} must both be (..., 2, 5, 3)"
        )
    axes = 3 if use_z else 2
    dist = torch.linalg.norm(tips[..., :axes] - demo[..., :axes], dim=-1)  # (..., 2, 5)
    valid = torch.isfinite(dist)
    r = torch.where(valid, gaussian_tolerance(torch.where(valid, dist, 0.0), bound, margin), 0.0)
    count = valid.sum(dim=(-2, -1))
    return torch.where(count > 0, r.sum(dim=(-2, -1)) / count.clamp(min=1), 0.0).float()
