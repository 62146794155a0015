"""Do two oriented boxes overlap? The separating-axis test (Gottschalk et al., "OBBTree", 1996)
for batches, in torch: 15 candidate axes (3 + 3 face normals, 9 edge cross products)."""

from __future__ import annotations

import torch


def boxes_overlap(
    center_a: torch.Tensor, rot_a: torch.Tensor, half_a: torch.Tensor,
    center_b: torch.Tensor, rot_b: torch.Tensor, half_b: torch.Tensor,
) -> torch.Tensor:  # fmt: skip
    """(...,) bool: boxes with world centres (..., 3), rotations (..., 3, 3) (columns = box axes in
    the world) and half-sizes (..., 3) intersect (touching counts as overlap)."""
    axes_a, axes_b = rot_a.transpose(-1, -2), rot_b.transpose(-1, -2)  # rows = axes
    cross = torch.linalg.cross(axes_a.unsqueeze(-2), axes_b.unsqueeze(-3), dim=-1).flatten(-3, -2)
    axes = torch.cat([axes_a, axes_b, cross], dim=-2)  # (..., 15, 3)
    # Parallel edges give a zero cross product: that axis separates nothing, so it is skipped.
    valid = axes.norm(dim=-1) > 1e-9
    d = center_b - center_a
    dist = (axes @ d.unsqueeze(-1)).squeeze(-1).abs()
    reach_a = ((axes @ rot_a).abs() * half_a.unsqueeze(-2)).sum(-1)
    reach_b = ((axes @ rot_b).abs() * half_b.unsqueeze(-2)).sum(-1)
    separated = valid & (dist > reach_a + reach_b)
    return ~separated.any(-1)
