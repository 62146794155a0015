"""Thumb retargeting heuristic: palm-local bone directions -> THJ5..THJ1 (paper, "Thumb").

The paper maps "in-plane orientation and elevation, together with proximal/distal inter-bone
angles" to THJ5-THJ1 with an unspecified lightweight heuristic. This one is *direction matching*
against the Shadow thumb's own kinematic structure (docs/retargeting.md has the figures):

  human bone (OpenXR)                    Shadow segment      joints that orient it
  b0 metacarpal  (CMC -> MCP)            thproximal          THJ5 (base swing), THJ4 (elevation)
  b1 proximal    (MCP -> IP)             thmiddle            THJ3 (hub elevation), THJ2 (flexion)
  b2 distal      (IP -> tip)             thdistal            THJ1 (flexion)

All directions are in the canonical palm frame (x thumb side, y dorsal, z distal), which for a right
hand is the Shadow right palm's frame. In it the Shadow right thumb is (MJCF, read off the model):
  thbase frame B = R_y(45 deg) (its z axis points distal and toward the thumb side),
  THJ5 rotates about -z_B, THJ4 and THJ3 about +x, THJ2 about -y, THJ1 about the distal body's x
  which (distal body rotated -90 deg about z) is again the middle segment's -y.
Each step is solved in closed form:
  1. metacarpal: d = B^T b0  = (-sin a sin t, -sin a cos t, cos a)  ->  THJ4 = a, THJ5 = t
     (a = elevation of the metacarpal off the thumb's rest direction, t = its in-plane orientation
     about that rest direction; t is meaningless at a = 0, so it fades to 0 below 0.1 rad).
  2. proximal, in the thproximal frame P = B R_z(-t) R_x(a):
     u = P^T b1 = (-sin b, -cos b sin c, cos b cos c)   ->  THJ3 = c, THJ2 = b
  3. distal, in the thmiddle frame M = P R_x(c) R_y(-b):
     v = M^T b2 = (-sin e, 0, cos e) (+ an out-of-plane part that the Shadow cannot follow) -> THJ1 = e
  4. THJ3 has only +-12 deg. THJ4 turns about the same axis (x of the thproximal frame; the thhub
     body adds no rotation), so R_x(a + e) R_x(c - e) = R_x(a) R_x(c): the bones fix only the sum
     a + c, and any split of it keeps the thmiddle/thdistal orientations unchanged. The default
     split is the least normalised strain (both joints as near their range centres as the sum
     allows, ``least_strain_split``): a choice from the kinematics alone, since the bones say
     nothing about it, where the earlier ``overflow`` split (THJ3 first, the excess into THJ4) put
     every frame whose hub angle passes 12 deg exactly on THJ3's limit (46-49 % of the bundled
     clip's frames; ``python -m apr_learning.dataset.limit_audit``).
So curl (MCP/IP flexion) drives THJ2/THJ1, opposition drives THJ4 (+ THJ5), spread (radial
abduction) drives THJ5/THJ4, and a thumb posed by the Shadow's own kinematics is recovered exactly.
Left hands use the mirrored canonical frame, in which they are right hands (see palm_frame).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Final

import mujoco
import numpy as np
from apr_hand.model import hands_model
from apr_hand.openxr import THUMB_CHAIN

from apr_retarget.rotations import clip, norm, rot_x, rot_y

THJ5_FADE_ELEVATION: Final[float] = 0.1  # rad: below this metacarpal elevation THJ5 fades to 0
# How THJ4 + THJ3 (one rotation axis, so one sum fixed by the bones) is shared between the two:
#   least_strain  both as near their range centres as the sum allows (``least_strain_split``; default);
#   overflow      THJ3 = the direction-matched hub angle inside its ±12°, the excess into THJ4
#                 (this project's earlier default: it piles every frame past 12° on THJ3's limit).
# Every split gives the same thmiddle/thdistal orientations; the hub's position moves with the
# thproximal segment (38 mm), which direction matching does not constrain.
THUMB_SPLITS: Final[tuple[str, ...]] = ("least_strain", "overflow")
DEFAULT_THUMB_SPLIT: Final[str] = "least_strain"

THUMB_INDEX = np.array(THUMB_CHAIN, dtype=np.int64)  # metacarpal, proximal, distal, tip


@lru_cache(maxsize=1)
def thumb_base_rotation() -> np.ndarray:
    """The right thbase body's rotation in its palm, from the compiled MJCF (~R_y(45 deg))."""
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, hands_model().body("rh_thbase").quat)
    return m.reshape(3, 3)


def thumb_angles(local_bones: np.ndarray) -> np.ndarray:
    """Thumb bones (T, 3, 3) [b0 metacarpal, b1 proximal, b2 distal] in the canonical palm frame ->
    (T, 5) [THJ5, THJ4, THJ3, THJ2, THJ1] (unclamped). Closed-form steps 1-3 of the module doc."""
    b = np.asarray(local_bones, dtype=np.float64)
    w = (b / norm(b)[..., None]) @ thumb_base_rotation()  # rows: B^T b_i, unit
    # 1. metacarpal direction d = (-sin a sin t, -sin a cos t, cos a) -> elevation a, swing t.
    elevation = np.arccos(clip(w[:, 0, 2], -1.0, 1.0))
    fade = clip(np.sin(elevation) * (1.0 / np.sin(THJ5_FADE_ELEVATION)), 0.0, 1.0)
    swing = np.arctan2(-w[:, 0, 0], -w[:, 0, 1]) * fade
    # 2. b1, b2 in the thproximal frame: u = R_x(a)^T R_z(-t)^T w = (w @ R_z(-t) R_x(a)) as rows.
    ct, st, ca, sa = np.cos(swing), np.sin(swing), np.cos(elevation), np.sin(elevation)
    prox = np.zeros((b.shape[0], 9))  # R_z(-t) R_x(a) in closed form, row-major
    prox[:, 0], prox[:, 1], prox[:, 2] = ct, st * ca, -st * sa
    prox[:, 3], prox[:, 4], prox[:, 5] = -st, ct * ca, -ct * sa
    prox[:, 7], prox[:, 8] = sa, ca
    u = w[:, 1:] @ prox.reshape(-1, 3, 3)  # (T, 2, 3)
    hub = np.arctan2(-u[:, 0, 1], u[:, 0, 2])
    flex = np.arcsin(clip(-u[:, 0, 0], -1.0, 1.0))
    # 3. b2 in the thmiddle frame M = R_x(c) R_y(-b): v = M^T u2.
    v = u[:, 1:] @ (rot_x(hub) @ rot_y(-flex))
    out = np.empty((b.shape[0], 5))
    out[:, 0], out[:, 1], out[:, 2], out[:, 3] = swing, elevation, hub, flex
    out[:, 4] = np.arctan2(-v[:, 0, 0], v[:, 0, 2])
    return out


def spill_hub_into_elevation(thumb5: np.ndarray, hub_limits: np.ndarray) -> np.ndarray:
    """Step 4, ``overflow`` split: move THJ3's excess over ``hub_limits`` (lo, hi) into THJ4 (same
    rotation axis). THJ3 keeps its direction-matched value inside its ±12°, so every frame whose hub
    angle passes 12° lands exactly on THJ3's limit."""
    out = np.array(thumb5, dtype=np.float64)
    hub = clip(out[:, 2], hub_limits[0], hub_limits[1])
    out[:, 1] += out[:, 2] - hub
    out[:, 2] = hub
    return out


def least_strain_split(total: np.ndarray, elevation_limits: np.ndarray, hub_limits: np.ndarray) -> np.ndarray:
    """(T, 2) [THJ4, THJ3] with THJ4 + THJ3 = ``total`` (T,) that keep both joints as near their
    range centres as the sum allows, in units of each joint's half range (the least normalised
    strain): minimise ((q4 - m4)/h4)² + ((q3 - m3)/h3)² subject to q4 + q3 = total and the box.

    Unconstrained, q_i = m_i + h_i² λ with λ = (total - m4 - m3) / (h4² + h3²): each joint takes a
    share of the sum proportional to its squared half range. The objective is convex along the line
    q4 = total - q3, so the box optimum is that q3 clipped to the feasible interval
    [max(lo3, total - hi4), min(hi3, total - lo4)]; a total beyond both ranges together leaves THJ3 at
    the nearer limit and THJ4 past its own (the retargeter's final clamp then stops it)."""
    total = np.asarray(total, dtype=np.float64)
    # Python floats for the constants: this runs per frame in the node (numpy calls on scalars cost).
    lo4, hi4 = float(elevation_limits[0]), float(elevation_limits[1])
    lo3, hi3 = float(hub_limits[0]), float(hub_limits[1])
    m4, m3, h4sq, h3sq = (lo4 + hi4) / 2, (lo3 + hi3) / 2, ((hi4 - lo4) / 2) ** 2, ((hi3 - lo3) / 2) ** 2
    q3 = (total - (m4 + m3)) * (h3sq / (h4sq + h3sq)) + m3
    # Clip to the feasible interval; past both ranges it is empty and the outer clip to THJ3's own
    # range leaves THJ3 at the nearer limit (clip(x, lo, hi) with lo > hi gives hi).
    q3 = clip(clip(q3, np.maximum(total - hi4, lo3), np.minimum(total - lo4, hi3)), lo3, hi3)
    return np.stack([total - q3, q3], axis=-1)


def split_hub_elevation(
    thumb5: np.ndarray, elevation_limits: np.ndarray, hub_limits: np.ndarray, split: str = DEFAULT_THUMB_SPLIT
) -> np.ndarray:
    """Step 4: THJ4 and THJ3 turn about one axis, so only their sum is fixed by the bones (the
    thmiddle and thdistal orientations); ``split`` shares it out (see ``THUMB_SPLITS``)."""
    if split == "overflow":
        return spill_hub_into_elevation(thumb5, hub_limits)
    if split == "least_strain":
        out = np.array(thumb5, dtype=np.float64)
        out[:, 1:3] = least_strain_split(out[:, 1] + out[:, 2], elevation_limits, hub_limits)
        return out
    raise ValueError(f"thumb split {split!r} unknown: use one of {', '.join(THUMB_SPLITS)}")


def thumb_bones(positions: np.ndarray) -> np.ndarray:
    """(T, 26, 3) joint positions -> (T, 3, 3) thumb bone vectors b0, b1, b2 (tracking frame)."""
    pts = np.asarray(positions, dtype=np.float64)[:, THUMB_INDEX]
    return pts[:, 1:] - pts[:, :-1]
