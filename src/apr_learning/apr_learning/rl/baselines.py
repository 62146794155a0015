"""Baseline rewards: PianoMime-style per-frame fingertip tracking toward the demonstrator.

Torch, so a rollout of host envs (their arrays read as CPU tensors) and one of batched device
worlds (their tensors) run the same code (``collect.py``).
"""

from __future__ import annotations

import torch
from apr_sim.env.reward import gaussian_tolerance


def fingertip_tracking_reward(
    fingertips: torch.Tensor, demo_fingertips: torch.Tensor, bound: float, margin: float, use_z: bool = False
) -> torch.Tensor:
    """r^track: mean over the 10 fingers of tol(‖p_tip - p_demo‖, (0, bound), margin) (the env's one
    ``apr_sim.env.reward.gaussian_tolerance``), per env, float32.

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
    r = torch.where(valid, gaussian_tolerance(torch.where(valid, dist, 0.0), (0.0, bound), margin), 0.0)
    count = valid.sum(dim=(-2, -1))
    return torch.where(count > 0, r.sum(dim=(-2, -1)) / count.clamp(min=1), 0.0).float()
