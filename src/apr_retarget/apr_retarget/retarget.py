"""Vector-bone retargeting of OpenXR skeletons (T, 26, 3) to the 24 Shadow Hand joints (batched)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final

import numpy as np
from apr_hand.limits import clamp_to_limits, hand_joint_limits, limit_sides
from apr_hand.openxr import NUM_JOINTS
from apr_hand.spec import HAND_JOINTS, LONG_FINGER_JOINTS, Side

from apr_retarget.errors import RetargetInputError
from apr_retarget.fingers import long_finger_flexion
from apr_retarget.palm_frame import palm_frame, to_palm
from apr_retarget.thumb import (
    DEFAULT_THUMB_SPLIT,
    THUMB_SPLITS,
    split_hub_elevation,
    thumb_angles,
    thumb_bones,
)
from apr_retarget.wrist import WRIST_ATTENUATION, wrist_angles

_J = {n: i for i, n in enumerate(HAND_JOINTS)}
# Where each computed angle goes in HAND_JOINTS order; J4 (abduction) and LFJ5 stay 0.
WRIST_SLOTS: Final[np.ndarray] = np.array([_J["WRJ2"], _J["WRJ1"]])
FINGER_SLOTS: Final[np.ndarray] = np.array(
    [[_J[j] for j in LONG_FINGER_JOINTS[f]] for f in ("index", "middle", "ring", "little")]
)  # (4, 3): J3 = MCP, J2 = PIP, J1 = DIP
THUMB_SLOTS: Final[np.ndarray] = np.array([_J[j] for j in ("THJ5", "THJ4", "THJ3", "THJ2", "THJ1")])
DRIVEN_SLOTS: Final[np.ndarray] = np.sort(
    np.concatenate([WRIST_SLOTS, FINGER_SLOTS.reshape(-1), THUMB_SLOTS])
)
"""The joints the retargeter sets, in HAND_JOINTS order; the J4 abductions and LFJ5 stay 0."""


def check_positions(positions: np.ndarray) -> np.ndarray:
    """(T, 26, 3) or (26, 3) -> float64 (T, 26, 3); raises RetargetInputError on shape or NaN."""
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim == 2:
        p = p[None]
    if p.ndim != 3 or p.shape[1:] != (NUM_JOINTS, 3):
        raise RetargetInputError(
            f"skeleton positions must have shape (T, {NUM_JOINTS}, 3) in OpenXR joint order, got {p.shape}"
        )
    if not np.isfinite(p).all():
        bad = np.unique(np.nonzero(~np.isfinite(p))[0])
        raise RetargetInputError(
            f"non-finite joint positions in frame(s) {bad[:10].tolist()}: drop untracked/invalid frames "
            "before retargeting"
        )
    return p


def retarget(
    positions: np.ndarray,
    side: Side,
    reference: np.ndarray | None = None,
    attenuation: float = WRIST_ATTENUATION,
    clamp: bool = True,
    thumb_split: str = DEFAULT_THUMB_SPLIT,
) -> np.ndarray:
    """Joint positions (T, 26, 3) of one hand -> Shadow joint angles (T, 24) in HAND_JOINTS order.

    ``reference``: the neutral palm frame (3, 3) for the wrist (default: the first frame's).
    Angles are clamped to the MJCF limits of ``side`` unless ``clamp`` is False. THJ4 + THJ3 (one
    axis) is always shared out within THJ3's ±12° by ``thumb_split`` (``thumb.THUMB_SPLITS``).
    """
    if side not in ("left", "right"):
        raise RetargetInputError(f"side must be 'left' or 'right', got {side!r}")
    check_thumb_split(thumb_split)
    return _retarget_checked(check_positions(positions), side, reference, attenuation, clamp, thumb_split)


def check_thumb_split(thumb_split: str) -> str:
    """``thumb_split`` if it is one of ``THUMB_SPLITS``; RetargetInputError naming them otherwise."""
    if thumb_split not in THUMB_SPLITS:
        raise RetargetInputError(f"thumb split {thumb_split!r} unknown: use one of {', '.join(THUMB_SPLITS)}")
    return thumb_split


def _retarget_checked(
    p: np.ndarray,
    side: Side,
    reference: np.ndarray | None,
    attenuation: float,
    clamp: bool,
    thumb_split: str = DEFAULT_THUMB_SPLIT,
) -> np.ndarray:
    frames = palm_frame(p, side)
    q = np.zeros((p.shape[0], len(HAND_JOINTS)))
    q[:, WRIST_SLOTS] = wrist_angles(frames, reference, attenuation)
    q[:, FINGER_SLOTS] = long_finger_flexion(p)
    thumb = thumb_angles(to_palm(frames, thumb_bones(p)))
    limits = hand_joint_limits(side)
    q[:, THUMB_SLOTS] = split_hub_elevation(
        thumb, limits[THUMB_SLOTS[1]], limits[THUMB_SLOTS[2]], thumb_split
    )
    return clamp_to_limits(q, side) if clamp else q


@dataclass
class StreamRetargeter:
    """Frame-by-frame retargeting of one hand for a live stream (the hand_retargeter node's core).

    The wrist reference is the first frame passed in unless ``reference`` is given; ``reset()``
    makes the next frame the reference again.
    """

    side: Side
    attenuation: float = WRIST_ATTENUATION
    reference: np.ndarray | None = None
    thumb_split: str = DEFAULT_THUMB_SPLIT
    _fixed: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        check_thumb_split(self.thumb_split)
        self._fixed = self.reference is not None
        hand_joint_limits(self.side)  # compiles the hands model once now, not inside the first frame

    def reset(self) -> None:
        """Take the next frame as the wrist reference (no-op with a fixed reference)."""
        if not self._fixed:
            self.reference = None

    def __call__(self, positions: np.ndarray) -> np.ndarray:
        """One frame (26, 3) -> (24,) joint angles."""
        return self.with_limits(positions)[0]

    def with_limits(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One frame (26, 3) -> (24,) joint angles, clamped, and (24,) int8: which driven joints
        the unclamped angle puts at or past a limit (``apr_hand.limits.limit_sides``; -1 lower,
        +1 upper, 0 inside or not driven)."""
        p = check_positions(positions)
        if self.reference is None:
            self.reference = palm_frame(p, self.side)[0]
        q = _retarget_checked(p, self.side, self.reference, self.attenuation, False, self.thumb_split)[0]
        sides = np.zeros(len(HAND_JOINTS), dtype=np.int8)
        sides[DRIVEN_SLOTS] = limit_sides(q, self.side)[DRIVEN_SLOTS]
        return clamp_to_limits(q, self.side), sides
