"""Sim graph: piano_sim, and a policy_server for it when policy:=CKPT is given.

    ros2 launch apr_bringup sim.launch.py song:=stan songs_dir:=/path/to/pianomime
    ros2 launch apr_bringup sim.launch.py policy:=runs/stan_apr/policy.pt viewer:=true
    ros2 launch apr_bringup sim.launch.py namespace:=/sim2 clock_topic:=clock

Both nodes run in ``namespace`` (default /apr); the policy topics are relative to it, so each
piano_sim talks only to its own server. Parameters come from config/sim.yaml (``params_file``);
the launch arguments below override it. piano_sim publishes sim time on /clock: give a second
graph ``clock_topic:=clock`` (then it is <namespace>/clock).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from apr_hand import topics

PACKAGE = "apr_bringup"
PARAMS_FILE = "sim.yaml"
ARGUMENTS = {
    "namespace": (topics.NAMESPACE, "namespace of the graph"),
    "song": ("stan", "song name or MIDI/PianoMime path"),
    "songs_dir": ("", "folder of songs"),
    "policy": ("", "TorchScript policy.pt served by a policy_server (empty: the IK prior alone)"),
    "realtime": ("true", "pace the sim at 20 Hz wall clock"),
    "viewer": ("false", "open MuJoCo's interactive viewer (needs a display)"),
    "clock_topic": ("/clock", "where sim time goes"),
}


def _truthy(text: str) -> bool:
    return text.strip().lower() in ("1", "true", "yes", "on")


def _nodes(context):
    """piano_sim (+ policy_server when a checkpoint is named), from the launch arguments."""
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    policy = arg["policy"]
    sim = {
        "song": arg["song"],
        "realtime": _truthy(arg["realtime"]),
        "viewer": _truthy(arg["viewer"]),
        "clock_topic": arg["clock_topic"],
        "policy_server": bool(policy),  # the server below, not a child process of piano_sim
    }
    if arg["songs_dir"]:  # empty strings are left out: launch_ros would read '' as YAML null
        sim["songs_dir"] = arg["songs_dir"]
    nodes = [
        Node(
            package="apr_sim",
            executable="piano_sim",
            name="piano_sim",
            namespace=arg["namespace"],
            output="screen",
            parameters=[LaunchConfiguration("params_file"), sim],
        )
    ]
    if policy:
        nodes.append(
            Node(
                package="apr_sim",
                executable="policy_server",
                name="policy_server",
                namespace=arg["namespace"],
                output="screen",
                parameters=[LaunchConfiguration("params_file"), {"checkpoint": policy}],
            )
        )
    return nodes


def generate_launch_description() -> LaunchDescription:
    """Launch description of the sim graph."""
    default_params = PathJoinSubstitution([FindPackageShare(PACKAGE), "config", PARAMS_FILE])
    declared = [
        DeclareLaunchArgument(name, default_value=default, description=text)
        for name, (default, text) in ARGUMENTS.items()
    ]
    declared.append(
        DeclareLaunchArgument("params_file", default_value=default_params, description="YAML parameter file")
    )
    return LaunchDescription([*declared, OpaqueFunction(function=_nodes)])
