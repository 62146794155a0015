"""The palm frame {f, l, n} of each skeleton frame (paper, "Palm frame construction")."""

from __future__ import annotations

import numpy as np
from apr_hand.openxr import JOINT_INDEX, PALM, WRIST
from apr_hand.spec import Side

from apr_retarget.rotations import cross, dot, unit

INDEX_PROXIMAL = JOINT_INDEX["index_proximal"]
RING_PROXIMAL = JOINT_INDEX["ring_proximal"]


def palm_frame(positions: np.ndarray, side: Side) -> np.ndarray:
    """Palm frames (T, 3, 3) of joint positions (T, 26, 3): columns [-l, n, f] (the *canonical* frame).

    f = (p_Palm - p_Wrist) / |.|                       forward, toward the fingers
    l = knuckle line IndexProximal -> RingProximal, Gram-Schmidt orthogonalised against f
    n = l x f (right hand), f x l (left hand)         dorsal normal, out of the back of the hand

    The columns are returned as (x, y, z) = (-l, n, f): x toward the thumb side, y dorsal, z distal.
    For a right hand these are exactly the axes of the Shadow right palm body, so bone directions
    expressed in this frame are Shadow palm coordinates. For a left hand the frame is a mirror image
    (det = -1): its coordinates are those of the mirrored (right) hand, and because the Shadow left
    MJCF is the mirror of the right one, the same joint values then pose the left hand correctly.
    Depends only on joint positions relative to each other: invariant to the hand's global pose.
    """
    p = np.asarray(positions, dtype=np.float64)
    f = unit(p[:, PALM] - p[:, WRIST])
    k = p[:, RING_PROXIMAL] - p[:, INDEX_PROXIMAL]
    l = unit(k - dot(k, f)[:, None] * f)
    out = np.empty((p.shape[0], 3, 3))
    out[:, :, 0] = -l
    out[:, :, 1] = cross(l, f) if side == "right" else cross(f, l)
    out[:, :, 2] = f
    return out


def to_palm(frames: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Vectors (T, k, 3) in the tracking frame -> palm-local b^L = C^T b (paper, thumb equation),
    in the canonical column order (thumb side, dorsal, distal). Row form: b^T C."""
    return np.asarray(vectors) @ frames
