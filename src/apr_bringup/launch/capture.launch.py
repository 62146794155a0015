"""Capture graph: quest_bridge + hand_markers + hand_retargeter, and reference_recorder with record:=true.

    ros2 launch apr_bringup capture.launch.py
    ros2 launch apr_bringup capture.launch.py record:=true out:=bags/my_clip notes:="free play"
    ros2 launch apr_bringup capture.launch.py namespace:=/studio2 params_file:=my_capture.yaml

Every node runs in ``namespace`` (default /apr) and names its topics relative to it, so a second
graph under another namespace does not cross-talk. Parameters come from config/capture.yaml
(``params_file``); the launch arguments below override it.
"""

from apr_hand.constants import SIDES
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from apr_hand import topics

PACKAGE = "apr_bringup"
PARAMS_FILE = "capture.yaml"
ARGUMENTS = {
    "namespace": (topics.NAMESPACE, "namespace of the graph"),
    "token": ("", "pairing token of the page (empty: random)"),
    "https": ("false", "serve HTTPS/WSS (the Wi-Fi route)"),
    "record": ("false", "also start reference_recorder"),
    "out": ("", "bag directory to create (with record:=true)"),
    "notes": ("", "operator notes stored in the bag"),
}
# What the recorder keeps, relative to the namespace: the reference clip and what it looks like.
RECORDED = tuple(
    name(side) for name in (topics.skeleton, topics.joint_states, topics.markers) for side in SIDES
)


def _truthy(text: str) -> bool:
    return text.strip().lower() in ("1", "true", "yes", "on")


def _nodes(context):
    """The nodes, with typed parameter values made from the launch arguments."""
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    params = LaunchConfiguration("params_file")
    namespace = arg["namespace"]
    bridge = {"https": _truthy(arg["https"])}
    if arg["token"]:  # empty strings are left out: launch_ros would read '' as YAML null
        bridge["token"] = arg["token"]
    nodes = [
        Node(
            package="apr_capture",
            executable="quest_bridge",
            name="quest_bridge",
            namespace=namespace,
            output="screen",
            parameters=[params, bridge],
        ),
        Node(
            package="apr_capture",
            executable="hand_markers",
            name="hand_markers",
            namespace=namespace,
            output="screen",
            parameters=[params],
        ),
        Node(
            package="apr_retarget",
            executable="hand_retargeter",
            name="hand_retargeter",
            namespace=namespace,
            output="screen",
            parameters=[params],
        ),
    ]
    if _truthy(arg["record"]):
        topics = [f"{namespace.rstrip('/')}/{t}" for t in RECORDED]  # the recorder takes absolute names
        recorder = {"out": arg["out"], "notes": arg["notes"], "topics": topics}
        recorder = {k: v for k, v in recorder.items() if v != ""}  # no out: the recorder says what to pass
        nodes.append(
            Node(
                package="apr_capture",
                executable="reference_recorder",
                name="reference_recorder",
                namespace=namespace,
                output="screen",
                parameters=[params, recorder],
            )
        )
    return nodes


def generate_launch_description() -> LaunchDescription:
    """Launch description of the capture graph."""
    default_params = PathJoinSubstitution([FindPackageShare(PACKAGE), "config", PARAMS_FILE])
    declared = [
        DeclareLaunchArgument(name, default_value=default, description=text)
        for name, (default, text) in ARGUMENTS.items()
    ]
    declared.append(
        DeclareLaunchArgument("params_file", default_value=default_params, description="YAML parameter file")
    )
    return LaunchDescription([*declared, OpaqueFunction(function=_nodes)])
