"""Shared CLI shell of every APR node: ``--help`` lists ROS parameters; ``--name value`` sets them."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from rclpy.parameter import Parameter

from apr_hand.topics import NAMESPACE

# Every node starts in this namespace and names its topics relative to it, so a whole graph moves
# with ``--namespace /other`` (or ``--ros-args -r __ns:=/other``, or a launch file's namespace).
DEFAULT_NAMESPACE = NAMESPACE
Params = dict[str, tuple[object, str]]


def parse_node_args(
    prog: str, description: str, params: dict[str, tuple[object, str]], argv: Sequence[str] | None
) -> tuple[list[Parameter], list[str]]:
    """Split argv into parameter overrides (from ``--param value`` flags) and rclpy.init args.

    ``params`` maps a parameter name to (default, help). Standard ``--ros-args -p name:=value``
    (and ``--params-file``) works as well; a flag given here wins over it. A boolean flag alone
    (``--realtime``) means true. ``--namespace NS`` moves the node (and its relative topics) to NS.
    """
    import sys

    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog=prog,
        description=description + " Every option is also a ROS parameter (--ros-args -p name:=value).",
    )
    for name, (default, help_text) in params.items():
        flag = "--" + name.replace("_", "-")
        if isinstance(default, bool):
            parser.add_argument(
                flag,
                dest=name,
                type=_bool,
                nargs="?",
                const=True,
                default=None,
                help=f"{help_text} [{default}]",
            )
        elif isinstance(default, list):
            parser.add_argument(flag, dest=name, nargs="*", default=None, help=f"{help_text} {default}")
        else:
            parser.add_argument(
                flag, dest=name, type=type(default), default=None, help=f"{help_text} [{default}]"
            )
    parser.add_argument(
        "--namespace",
        default=None,
        metavar="NS",
        help=f"node namespace; topics are relative to it [{DEFAULT_NAMESPACE}]",
    )
    ns = vars(parser.parse_args(remove_ros_args(["prog", *argv])[1:]))
    namespace = ns.pop("namespace")
    overrides = [Parameter(k, value=v) for k, v in ns.items() if v is not None]
    # rclpy.init reads the --ros-args part itself and ignores the rest. The first matching remap
    # rule wins in rcl, so a --namespace flag goes in front of any user-given __ns remap.
    head = ["--ros-args", "-r", f"__ns:={namespace}", "--"] if namespace else []
    return overrides, ["prog", *head, *argv]


def stop_on_signals() -> list[bool]:
    """Install SIGINT/SIGTERM handlers that only set the returned flag (``flag[0]``).

    Nodes poll it between spins: rclpy's own handler would shut the context down mid-callback, and
    a recorder must get to close its bag.
    """
    import signal

    stop = [False]

    def _stop(signum, frame) -> None:
        stop[0] = True

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    return stop


def _bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true/false, got {text!r}")


def declare(node, params: Params) -> dict[str, object]:
    """Declare every parameter with its default and return the effective values."""
    return {name: node.declare_parameter(name, default).value for name, (default, _) in params.items()}


def child_ros_args(node) -> list[str]:
    """``--ros-args`` that start a helper process in ``node``'s namespace (e.g. a policy server)."""
    return ["--ros-args", "-r", f"__ns:={node.get_namespace()}"]
