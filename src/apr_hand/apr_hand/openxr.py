"""The 26 OpenXR hand joints: names, order and bone chains (the project's one source of truth)."""

from __future__ import annotations

from typing import Final

from apr_hand.constants import FINGERS, SIDES

# XR_EXT_hand_tracking XrHandJointEXT order. Index i here is index i of HandSkeleton.poses.
OPENXR_JOINTS: Final[tuple[str, ...]] = (
    "palm",
    "wrist",
    "thumb_metacarpal",
    "thumb_proximal",
    "thumb_distal",
    "thumb_tip",
    "index_metacarpal",
    "index_proximal",
    "index_intermediate",
    "index_distal",
    "index_tip",
    "middle_metacarpal",
    "middle_proximal",
    "middle_intermediate",
    "middle_distal",
    "middle_tip",
    "ring_metacarpal",
    "ring_proximal",
    "ring_intermediate",
    "ring_distal",
    "ring_tip",
    "little_metacarpal",
    "little_proximal",
    "little_intermediate",
    "little_distal",
    "little_tip",
)
NUM_JOINTS: Final[int] = len(OPENXR_JOINTS)
JOINT_INDEX: Final[dict[str, int]] = {name: i for i, name in enumerate(OPENXR_JOINTS)}

PALM: Final[int] = JOINT_INDEX["palm"]
WRIST: Final[int] = JOINT_INDEX["wrist"]

# The four long fingers: Metacarpal -> Proximal -> Intermediate -> Distal -> Tip.
LONG_FINGERS: Final[tuple[str, ...]] = ("index", "middle", "ring", "little")
LONG_FINGER_CHAINS: Final[dict[str, tuple[int, int, int, int, int]]] = {
    f: tuple(JOINT_INDEX[f"{f}_{s}"] for s in ("metacarpal", "proximal", "intermediate", "distal", "tip"))
    for f in LONG_FINGERS
}
# The thumb has no intermediate phalanx: Metacarpal -> Proximal -> Distal -> Tip.
THUMB_CHAIN: Final[tuple[int, int, int, int]] = tuple(
    JOINT_INDEX[f"thumb_{s}"] for s in ("metacarpal", "proximal", "distal", "tip")
)
FINGERTIPS: Final[tuple[int, ...]] = tuple(JOINT_INDEX[f"{f}_tip"] for f in FINGERS)

# WebXR's XRHand has the same joints minus the palm, in the same order, with these names
# (the phalanges are "phalanx-proximal" etc., e.g. "index-finger-phalanx-intermediate").
_WEBXR_FINGER = {
    "thumb": "thumb",
    "index": "index-finger",
    "middle": "middle-finger",
    "ring": "ring-finger",
    "little": "pinky-finger",
}
_WEBXR_PART = {"metacarpal": "metacarpal", "tip": "tip"}
WEBXR_JOINTS: Final[tuple[str, ...]] = ("wrist",) + tuple(
    f"{_WEBXR_FINGER[n.split('_')[0]]}-{_WEBXR_PART.get(n.split('_')[1], 'phalanx-' + n.split('_')[1])}"
    for n in OPENXR_JOINTS[2:]
)

# HandSkeleton.handedness: the index into SIDES.
LEFT: Final[int] = SIDES.index("left")
RIGHT: Final[int] = SIDES.index("right")
