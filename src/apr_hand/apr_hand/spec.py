"""Shadow Hand joint, actuator and fingertip names and orders: the one source of truth.

Every package (retargeting, features, simulation, learning, metrics) imports these names and
orders; nothing else spells a Shadow joint name.

Per hand (prefix ``lh_`` / ``rh_``):
  * 24 hand joints in MJCF order (``HAND_JOINTS``),
  * 3 forearm slide joints added by APR Pianist (``FOREARM_JOINTS``), first in the tree,
  * 23 actuators: 3 forearm + the MJCF's 20 (``ACTUATORS``); the four ``*J0`` actuators drive the
    J1 + J2 tendon of a long finger, so their target is q_J1 + q_J2.
Both hands: left first, then right. Action = [left 23, right 23, sustain] (47).
"""

from __future__ import annotations

from typing import Final

from apr_hand.constants import FINGERS, SIDES, Side  # noqa: F401 - SIDES: this module's API too

PREFIX: Final[dict[str, str]] = {"left": "lh_", "right": "rh_"}

# The 24 joints of one Shadow Hand, in the MJCF's kinematic-tree order (unprefixed).
HAND_JOINTS: Final[tuple[str, ...]] = (
    "WRJ2", "WRJ1",
    "FFJ4", "FFJ3", "FFJ2", "FFJ1",
    "MFJ4", "MFJ3", "MFJ2", "MFJ1",
    "RFJ4", "RFJ3", "RFJ2", "RFJ1",
    "LFJ5", "LFJ4", "LFJ3", "LFJ2", "LFJ1",
    "THJ5", "THJ4", "THJ3", "THJ2", "THJ1",
)  # fmt: skip
# Forearm slides added on a mount body above the hand's root, along the *world* axes of the scene:
# tx = world x (toward the player, across the key length), ty = world y (along the keyboard),
# tz = world z (up). They come first in each hand's qpos block.
FOREARM_JOINTS: Final[tuple[str, ...]] = ("forearm_tx", "forearm_ty", "forearm_tz")
ARM_JOINTS: Final[tuple[str, ...]] = FOREARM_JOINTS + HAND_JOINTS  # 27 per hand

# Actuators of one hand in action order (unprefixed). *J0 = tendon J1 + J2 of that finger.
HAND_ACTUATORS: Final[tuple[str, ...]] = (
    "A_WRJ2", "A_WRJ1",
    "A_THJ5", "A_THJ4", "A_THJ3", "A_THJ2", "A_THJ1",
    "A_FFJ4", "A_FFJ3", "A_FFJ0",
    "A_MFJ4", "A_MFJ3", "A_MFJ0",
    "A_RFJ4", "A_RFJ3", "A_RFJ0",
    "A_LFJ5", "A_LFJ4", "A_LFJ3", "A_LFJ0",
)  # fmt: skip
FOREARM_ACTUATORS: Final[tuple[str, ...]] = ("A_forearm_tx", "A_forearm_ty", "A_forearm_tz")
ACTUATORS: Final[tuple[str, ...]] = FOREARM_ACTUATORS + HAND_ACTUATORS  # 23 per hand
# Which joints a tendon actuator's target sums (q_J1 + q_J2).
TENDON_ACTUATOR_JOINTS: Final[dict[str, tuple[str, str]]] = {
    f"A_{f}J0": (f"{f}J1", f"{f}J2") for f in ("FF", "MF", "RF", "LF")
}

NUM_HAND_JOINTS: Final[int] = len(HAND_JOINTS)  # 24
NUM_ARM_JOINTS: Final[int] = len(ARM_JOINTS)  # 27
NUM_ACTUATORS_PER_HAND: Final[int] = len(ACTUATORS)  # 23
NUM_HAND_ACTUATORS: Final[int] = 2 * NUM_ACTUATORS_PER_HAND  # 46
ACTION_DIM: Final[int] = NUM_HAND_ACTUATORS + 1  # 47: + sustain pedal
SUSTAIN_ACTION_INDEX: Final[int] = NUM_HAND_ACTUATORS

# Fingertips, in PianoMime's column order after the wrist: thumb, index, middle, ring, little.
FINGERTIP_BODIES: Final[tuple[str, ...]] = ("thdistal", "ffdistal", "mfdistal", "rfdistal", "lfdistal")
FINGERTIP_SITES: Final[tuple[str, ...]] = tuple(f"{f}_tip" for f in FINGERS)
WRIST_SITE: Final[str] = "wrist_site"

# The 18 joints of the APR features and the naturalness metrics (paper, "Building the Reference
# Dataset"): both wrist joints, J3/J2/J1 (MCP/PIP/DIP) of the four long fingers, and the thumb's
# THJ5, THJ3, THJ2, THJ1. The finger abduction joints (J4, LFJ5) are excluded because the
# retargeter sets them to zero, and THJ4 because the tracker's splay estimate is noisy (the thumb
# retargeter still drives THJ4: the thumb cannot oppose without it).
FEATURE_JOINTS: Final[tuple[str, ...]] = (
    "WRJ2", "WRJ1",
    "FFJ3", "FFJ2", "FFJ1",
    "MFJ3", "MFJ2", "MFJ1",
    "RFJ3", "RFJ2", "RFJ1",
    "LFJ3", "LFJ2", "LFJ1",
    "THJ5", "THJ3", "THJ2", "THJ1",
)  # fmt: skip
NUM_FEATURE_JOINTS: Final[int] = len(FEATURE_JOINTS)  # 18
# Φ of one hand (paper Eq. features): 18 angles, 18 velocities, 5 fingertip heights.
FEATURE_DIM: Final[int] = 2 * NUM_FEATURE_JOINTS + 5  # 41
TRANSITION_DIM: Final[int] = 2 * FEATURE_DIM  # 82: (Φ(s_t), Φ(s_t+1))
# The long fingers' (MCP, PIP, DIP) = (J3, J2, J1), for retargeting and the BSE/FAC metrics.
LONG_FINGER_JOINTS: Final[dict[str, tuple[str, str, str]]] = {
    "index": ("FFJ3", "FFJ2", "FFJ1"),
    "middle": ("MFJ3", "MFJ2", "MFJ1"),
    "ring": ("RFJ3", "RFJ2", "RFJ1"),
    "little": ("LFJ3", "LFJ2", "LFJ1"),
}


def prefixed(side: Side, names: tuple[str, ...] | list[str]) -> list[str]:
    """Names with the hand's prefix, e.g. ``prefixed("right", ["WRJ2"]) == ["rh_WRJ2"]``."""
    if side not in PREFIX:
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    return [PREFIX[side] + n for n in names]
