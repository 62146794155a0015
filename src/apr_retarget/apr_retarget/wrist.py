"""Wrist retargeting: Delta R = R_ref^-1 R_cur, intrinsic YXZ Euler, attenuated (paper, "Wrist")."""

from __future__ import annotations

from typing import Final

import numpy as np

from apr_retarget.rotations import matrix_to_euler_yxz

WRIST_ATTENUATION: Final[float] = 0.8  # the paper's factor for the Shadow's smaller wrist range


# Neutral reference "palm_down": palm facing down (-z), fingers along +x of the tracking frame
# (REP-103 axes), the piano player's rest pose. Canonical columns (thumb side, dorsal, distal): the
# right thumb points to +y (left), the left thumb to -y, so the left frame is the mirror (det -1).
PALM_DOWN_REFERENCE: Final[dict[str, np.ndarray]] = {
    "right": np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    "left": np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
}


def wrist_angles(
    frames: np.ndarray, reference: np.ndarray | None = None, attenuation: float = WRIST_ATTENUATION
) -> np.ndarray:
    """Palm frames (T, 3, 3) -> (T, 2) [WRJ2, WRJ1].

    Delta R = R_ref^-1 R_cur with R the canonical palm frame (x thumb side, y dorsal, z distal) and
    R_ref = ``reference`` (a neutral pose's frame) or the first frame. Delta R = R_y(yaw) R_x(pitch)
    R_z(roll) (intrinsic YXZ): yaw about the dorsal normal = radial/ulnar deviation -> WRJ2, pitch
    about the lateral axis = flexion/extension -> WRJ1, roll (pronation) is dropped; both are
    multiplied by ``attenuation``. The Shadow palm is R_y(WRJ2) R_x(WRJ1) of its forearm, so with
    attenuation 1 the decomposition is exact.
    """
    frames = np.asarray(frames, dtype=np.float64)
    ref = frames[0] if reference is None else np.asarray(reference, dtype=np.float64)
    delta = ref.T @ frames  # R_ref^-1 R_cur (R^-1 = R^T, also for the mirrored frames, det -1)
    yaw, pitch, _ = matrix_to_euler_yxz(delta)
    out = np.empty((frames.shape[0], 2))
    out[:, 0], out[:, 1] = yaw, pitch
    return attenuation * out
