"""Live mirror graph: quest_bridge + hand_markers + hand_retargeter + hand_mirror (play the sim piano).

    ros2 launch apr_bringup mirror.launch.py
    ros2 launch apr_bringup mirror.launch.py https:=true scale:=1.2 audio:=wav out:=out/mirror
    ros2 launch apr_bringup mirror.launch.py namespace:=/studio2 params_file:=my_mirror.yaml

Open the URL the bridge prints in the Quest browser, press Start, rest both hands as on a keyboard
and hold still: the mirror calibrates on that pose, then the sim's Shadow Hands follow yours and the
keys they press sound (docs/mirror.md). Every node runs in ``namespace`` (default /apr) with topics
relative to it. Parameters come from config/mirror.yaml (``params_file``); the launch arguments below
override it. Without ``ros2 launch`` (the venv), ``scripts/mirror.sh`` starts the same four nodes.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from apr_hand import topics

PACKAGE = "apr_bringup"
PARAMS_FILE = "mirror.yaml"
ARGUMENTS = {
    "namespace": (topics.NAMESPACE, "namespace of the graph"),
    "token": ("", "pairing token of the page (empty: random)"),
    "https": ("false", "serve HTTPS/WSS (the Wi-Fi route)"),
    "scale": ("", "forearm motion per wrist motion (empty: the YAML's, 1.0)"),
    "audio": ("", "auto | live | wav | off (empty: the YAML's, auto)"),
    "out": ("", "folder of the MIDI/WAV files (empty: the YAML's, out/mirror)"),
}


def _truthy(text: str) -> bool:
    return text.strip().lower() in ("1", "true", "yes", "on")


def _nodes(context):
    """The four nodes, with typed parameter values made from the launch arguments."""
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    params = LaunchConfiguration("params_file")
    namespace = arg["namespace"]
    bridge = {"https": _truthy(arg["https"])}
    if arg["token"]:  # empty strings are left out: launch_ros would read '' as YAML null
        bridge["token"] = arg["token"]
    mirror = {}
    if arg["scale"]:
        mirror["scale"] = float(arg["scale"])
    if arg["audio"]:
        mirror["audio"] = arg["audio"]
    if arg["out"]:
        mirror["out"] = arg["out"]
    return [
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
        Node(
            package="apr_sim",
            executable="hand_mirror",
            name="hand_mirror",
            namespace=namespace,
            output="screen",
            parameters=[params, mirror],
        ),
    ]


def generate_launch_description() -> LaunchDescription:
    """Launch description of the live mirror graph."""
    default_params = PathJoinSubstitution([FindPackageShare(PACKAGE), "config", PARAMS_FILE])
    declared = [
        DeclareLaunchArgument(name, default_value=default, description=text)
        for name, (default, text) in ARGUMENTS.items()
    ]
    declared.append(
        DeclareLaunchArgument("params_file", default_value=default_params, description="YAML parameter file")
    )
    return LaunchDescription([*declared, OpaqueFunction(function=_nodes)])
