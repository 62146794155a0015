"""Long-finger flexion: MCP, PIP, DIP as angles between consecutive bone vectors (paper, Eq. finger)."""

from __future__ import annotations

import numpy as np
from apr_hand.openxr import LONG_FINGER_CHAINS, LONG_FINGERS

from apr_retarget.rotations import angle_between

# (4 fingers, 5 joints): Metacarpal, Proximal, Intermediate, Distal, Tip.
CHAIN_INDEX = np.array([LONG_FINGER_CHAINS[f] for f in LONG_FINGERS], dtype=np.int64)


def long_finger_flexion(positions: np.ndarray) -> np.ndarray:
    """(T, 26, 3) joint positions -> (T, 4, 3) [MCP, PIP, DIP] of index, middle, ring, little.

    theta_k = arccos(b_k . b_k+1 / (|b_k| |b_k+1|)), b_k = p_k+1 - p_k (k = 0, 1, 2): unsigned, in
    [0, pi]. Evaluated as atan2(|b_k x b_k+1|, b_k . b_k+1), the same angle without arccos's loss
    of precision at 0 and pi. Abduction is not computed (set to zero downstream).
    """
    pts = np.asarray(positions, dtype=np.float64)[:, CHAIN_INDEX]  # (T, 4, 5, 3)
    bones = pts[:, :, 1:] - pts[:, :, :-1]  # (T, 4, 4, 3)
    return angle_between(bones[:, :, :-1], bones[:, :, 1:])
