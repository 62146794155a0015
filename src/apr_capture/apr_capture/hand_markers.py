"""hand_markers node: HandSkeleton -> visualization_msgs/MarkerArray (26 joints + bones per hand).

Subscribes ``<topic_prefix>/{left,right}/skeleton`` (relative to the node's namespace, default
``/apr``) and publishes ``<topic_prefix>/{left,right}/markers`` for RViz / Foxglove: one
SPHERE_LIST of the valid joints (``ns`` = ``<side>_joints``, one colour per finger) and one
LINE_LIST of the bones whose two ends are valid (``ns`` = ``<side>_bones``), in the skeleton's
frame and stamp. An untracked hand (or one with no valid joint) deletes both markers.
Works on anything that publishes skeletons: quest_bridge, capture_replay, a replayed bag.
"""

from __future__ import annotations

import time
from typing import Final

import rclpy
from apr_hand.constants import SIDES
from apr_hand.node_cli import DEFAULT_NAMESPACE, Params, declare, parse_node_args, stop_on_signals
from apr_hand.openxr import FINGERS, LONG_FINGER_CHAINS, OPENXR_JOINTS, PALM, THUMB_CHAIN, WRIST
from geometry_msgs.msg import Point
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from apr_hand import topics
from apr_msgs.msg import HandSkeleton

PARAMS: Params = {
    "topic_prefix": (topics.HANDS, "topics are <prefix>/<side>/skeleton in and <prefix>/<side>/markers out"),
    "joint_diameter": (0.012, "sphere diameter of a joint [m]"),
    "bone_width": (0.005, "line width of a bone [m]"),
    "lifetime_s": (0.5, "markers vanish after this long without a new skeleton (0: never)"),
}


def _bones() -> tuple[tuple[int, int], ...]:
    """(parent, child) joint indices: wrist-palm, wrist to each metacarpal, then each finger chain."""
    bones: list[tuple[int, int]] = [(WRIST, PALM)]
    for chain in (THUMB_CHAIN, *LONG_FINGER_CHAINS.values()):
        bones.append((WRIST, chain[0]))
        bones.extend(zip(chain[:-1], chain[1:], strict=True))
    return tuple(bones)


BONES: Final[tuple[tuple[int, int], ...]] = _bones()
_FINGER_RGB: Final[dict[str, tuple[float, float, float]]] = {
    "thumb": (0.95, 0.45, 0.1),
    "index": (0.2, 0.7, 0.25),
    "middle": (0.15, 0.5, 0.95),
    "ring": (0.75, 0.3, 0.85),
    "little": (0.95, 0.8, 0.15),
}


def _joint_rgb(i: int) -> tuple[float, float, float]:
    finger = OPENXR_JOINTS[i].split("_")[0]
    return _FINGER_RGB[finger] if finger in FINGERS else (0.85, 0.85, 0.85)  # palm, wrist: grey


JOINT_COLORS: Final[tuple[ColorRGBA, ...]] = tuple(
    ColorRGBA(r=r, g=g, b=b, a=1.0) for r, g, b in map(_joint_rgb, range(len(OPENXR_JOINTS)))
)


def skeleton_markers(
    msg: HandSkeleton, joint_diameter: float = 0.012, bone_width: float = 0.005, lifetime_s: float = 0.5
) -> MarkerArray:
    """The two markers (joints, bones) of one hand; DELETE actions when nothing is valid to draw."""
    side = SIDES[msg.handedness] if msg.handedness < len(SIDES) else f"hand{msg.handedness}"
    points = [Point(x=p.position.x, y=p.position.y, z=p.position.z) for p in msg.poses]
    valid = [bool(v) and msg.tracked for v in msg.valid]
    joints, bones = Marker(), Marker()
    for marker, kind, mid in ((joints, "joints", 0), (bones, "bones", 1)):
        marker.header = msg.header
        marker.ns = f"{side}_{kind}"
        marker.id = mid
        marker.pose.orientation.w = 1.0
        marker.lifetime.sec, marker.lifetime.nanosec = divmod(round(lifetime_s * 1e9), 1_000_000_000)
    if not any(valid):
        joints.action = bones.action = Marker.DELETE
        return MarkerArray(markers=[joints, bones])
    joints.type, joints.action = Marker.SPHERE_LIST, Marker.ADD
    joints.scale.x = joints.scale.y = joints.scale.z = float(joint_diameter)
    joints.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
    shown = [i for i, ok in enumerate(valid) if ok]
    joints.points = [points[i] for i in shown]
    joints.colors = [JOINT_COLORS[i] for i in shown]
    bones.type, bones.action = Marker.LINE_LIST, Marker.ADD
    bones.scale.x = float(bone_width)
    bones.color = ColorRGBA(r=0.9, g=0.9, b=0.9, a=0.9)
    bones.points = [points[j] for a, b in BONES if valid[a] and valid[b] for j in (a, b)]
    return MarkerArray(markers=[joints, bones])


class HandMarkers(Node):
    """Republishes each hand's skeleton as a MarkerArray."""

    def __init__(self, overrides=None) -> None:
        super().__init__("hand_markers", namespace=DEFAULT_NAMESPACE, parameter_overrides=overrides or [])
        self.p = declare(self, PARAMS)
        prefix = str(self.p["topic_prefix"])
        self.published = 0
        self.pubs = {}
        for side in SIDES:
            self.pubs[side] = self.create_publisher(MarkerArray, topics.markers(side, prefix), 10)
            self.create_subscription(
                HandSkeleton,
                topics.skeleton(side, prefix),
                lambda m, s=side: self.on_skeleton(s, m),
                qos_profile_sensor_data,
            )
        self.get_logger().info(f"markers on {self.resolve_topic_name(prefix)}/{{left,right}}/markers")

    def on_skeleton(self, side: str, msg: HandSkeleton) -> None:
        markers = skeleton_markers(
            msg, float(self.p["joint_diameter"]), float(self.p["bone_width"]), float(self.p["lifetime_s"])
        )
        self.pubs[side].publish(markers)
        self.published += 1


def main(argv: list[str] | None = None) -> None:
    """Console entry point: ``hand_markers [--topic-prefix hands] [--namespace /apr] [--ros-args ...]``."""
    overrides, ros_argv = parse_node_args("hand_markers", __doc__.splitlines()[0], PARAMS, argv)
    rclpy.init(args=ros_argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    node = HandMarkers(overrides)
    t0 = time.monotonic()
    try:
        while not stop[0] and rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
    finally:
        node.get_logger().info(f"published {node.published} marker arrays in {time.monotonic() - t0:.1f} s")
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
