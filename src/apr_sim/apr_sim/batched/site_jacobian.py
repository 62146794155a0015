"""Translational site Jacobians of a batch of configurations from their kinematics alone.

For a model of hinge and slide joints, column d of site s's Jacobian is

    hinge d:  a_d × (p_s − r_d)      slide d:  a_d      (0 unless joint d moves site s's body)

with a_d, r_d the joint's world axis and anchor (``xaxis``, ``xanchor`` after kinematics) and p_s the
site's world position: what ``mj_jacSite`` returns (its ``jacp``), for every world at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import torch


@dataclass(frozen=True)
class SiteJacobianLayout:
    """Which joints move which sites (``moves[s, j]``) and which joints are hinges, for a model
    whose joints are all hinges or slides with one dof each (then dof j = joint j)."""

    site_ids: np.ndarray  # (S,)
    moves: np.ndarray  # (S, njnt) bool
    is_hinge: np.ndarray  # (njnt,) bool

    @classmethod
    def of(cls, model: mujoco.MjModel, site_ids: np.ndarray) -> SiteJacobianLayout:
        types = model.jnt_type
        if not np.all((types == mujoco.mjtJoint.mjJNT_HINGE) | (types == mujoco.mjtJoint.mjJNT_SLIDE)):
            raise ValueError("site Jacobians from kinematics need a model of hinge and slide joints only")
        if model.nv != model.njnt:
            raise ValueError("site Jacobians from kinematics need one dof per joint")
        site_ids = np.asarray(site_ids, dtype=np.int64)
        moves = np.zeros((len(site_ids), model.njnt), dtype=bool)
        for s, sid in enumerate(site_ids):
            body = int(model.site_bodyid[sid])
            while body > 0:
                start, num = model.body_jntadr[body], model.body_jntnum[body]
                moves[s, start : start + num] = True
                body = int(model.body_parentid[body])
        return cls(site_ids, moves, types == mujoco.mjtJoint.mjJNT_HINGE)


def site_jacobians(
    site_pos: torch.Tensor,
    joint_anchor: torch.Tensor,
    joint_axis: torch.Tensor,
    moves: torch.Tensor,
    is_hinge: torch.Tensor,
) -> torch.Tensor:
    """(B, S, 3, njnt) Jacobians of S sites (B, S, 3) for joints with anchors/axes (B, njnt, 3)
    (module docstring); ``moves`` (S, njnt) and ``is_hinge`` (njnt,) bool from the layout."""
    lever = site_pos.unsqueeze(2) - joint_anchor.unsqueeze(1)  # (B, S, J, 3)
    axis = joint_axis.unsqueeze(1).expand_as(lever)
    col = torch.where(is_hinge[None, None, :, None], torch.linalg.cross(axis, lever, dim=-1), axis)
    col = col * moves[None, :, :, None].to(col.dtype)
    return col.transpose(-1, -2)
