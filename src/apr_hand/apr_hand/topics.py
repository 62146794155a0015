"""Topic names of the node graph: the one place they are spelled.

Nodes name their topics relative to their namespace (``NAMESPACE`` by default), so a whole graph
moves with ``--namespace``; bags and offline readers see the absolute names (``absolute``).
"""

from __future__ import annotations

from typing import Final

from apr_hand.constants import Side

NAMESPACE: Final[str] = "/apr"

HANDS: Final[str] = "hands"  # the tracked (and retargeted) hands
SIM_HANDS: Final[str] = "sim/hands"  # piano_sim's hands: hand_retargeter owns hands/{side}/joint_states
KEYS: Final[str] = "piano/keys"
SUSTAIN: Final[str] = "piano/sustain"
GOAL: Final[str] = "piano/goal"
NOTES: Final[str] = "piano/notes"  # hand_mirror's note on/off events
MIRROR_CALIBRATE: Final[str] = "mirror/calibrate"  # std_msgs/Empty: hand_mirror retakes its calibration
MIRROR_VIEW: Final[str] = "mirror/view"  # std_msgs/String JSON, latched: hand_mirror's view model + placement
CLOCK: Final[str] = "/clock"  # absolute: what use_sim_time nodes read
POLICY_OBSERVATION: Final[str] = "policy/observation"
POLICY_ACTION: Final[str] = "policy/action"
POLICY_INFO: Final[str] = "policy/info"
CAPTURE_METADATA: Final[str] = "capture/metadata"


def skeleton(side: Side, prefix: str = HANDS) -> str:
    """apr_msgs/HandSkeleton of one tracked hand, e.g. ``hands/left/skeleton``."""
    return f"{prefix}/{side}/skeleton"


def joint_states(side: Side, prefix: str = HANDS) -> str:
    """sensor_msgs/JointState of one Shadow Hand, e.g. ``hands/left/joint_states``."""
    return f"{prefix}/{side}/joint_states"


def markers(side: Side, prefix: str = HANDS) -> str:
    """visualization_msgs/MarkerArray drawing one tracked hand."""
    return f"{prefix}/{side}/markers"


def absolute(name: str, namespace: str = NAMESPACE) -> str:
    """The name a relative topic resolves to in ``namespace`` (absolute names are kept)."""
    return name if name.startswith("/") else f"{namespace.rstrip('/')}/{name}"
