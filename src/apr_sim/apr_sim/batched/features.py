"""Φ(s) of both hands for B worlds in torch: ``apr_hand.features`` (``FeatureStream``) batched.

Same definitions, same constants: q̄ from the MJCF limits, q̇̄ = clip(backward difference / V_MAX),
z̄ = clip((z_tip − z_wrist) / 0.1); float32 output (B, 2, 41) like the CPU env's info.
"""

from __future__ import annotations

import numpy as np
import torch
from apr_hand.features import FEATURE_JOINT_INDEX, HEIGHT_SCALE, V_MAX, feature_joint_limits


class BatchedFeatureStream:
    """``reset(q, heights, rows)`` / ``push(q, heights)`` as ``FeatureStream`` for (B, 2, 24) joints
    and (B, 2, 5) heights; ``rows`` (B,) bool restarts only those worlds (zero velocity)."""

    def __init__(self, dt: float, device: torch.device | str = "cpu"):
        self.dt = float(dt)
        lim = torch.as_tensor(np.array(feature_joint_limits()), dtype=torch.float64, device=device)
        self._lo, self._span = lim[:, 0], lim[:, 1] - lim[:, 0]
        self._index = torch.as_tensor(FEATURE_JOINT_INDEX, device=device)
        self._prev: torch.Tensor | None = None

    def _phi(self, q18: torch.Tensor, qdot18: torch.Tensor, heights: torch.Tensor) -> torch.Tensor:
        q_bar = (q18 - self._lo) / self._span
        qdot_bar = torch.clamp(qdot18 / V_MAX, -1.0, 1.0)
        z_bar = torch.clamp(heights / HEIGHT_SCALE, -1.0, 1.0)
        return torch.cat([q_bar, qdot_bar, z_bar], dim=-1).to(torch.float32)

    def reset(
        self, q24: torch.Tensor, heights: torch.Tensor, rows: torch.Tensor | None = None
    ) -> torch.Tensor:
        q18 = q24[..., self._index].to(torch.float64)
        if self._prev is None or rows is None:
            self._prev = q18.clone()
        else:
            self._prev = torch.where(rows[:, None, None], q18, self._prev)
        return self._phi(q18, torch.zeros_like(q18), heights.to(torch.float64))

    def push(self, q24: torch.Tensor, heights: torch.Tensor) -> torch.Tensor:
        if self._prev is None:
            raise RuntimeError("BatchedFeatureStream.push before reset")
        q18 = q24[..., self._index].to(torch.float64)
        qdot = (q18 - self._prev) / self.dt
        self._prev = q18.clone()
        return self._phi(q18, qdot, heights.to(torch.float64))
