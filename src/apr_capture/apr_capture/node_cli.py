"""Shared CLI shell of the capture nodes: ``--help`` lists ROS parameters; ``--name value`` sets them."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from rclpy.parameter import Parameter


def parse_node_args(
    prog: str, description: str, params: dict[str, tuple[object, str]], argv: Sequence[str] | None
) -> tuple[list[Parameter], list[str]]:
    """Split argv into parameter overrides (from ``--param value`` flags) and rclpy.init args.

    ``params`` maps a parameter name to (default, help). Standard ``--ros-args -p name:=value``
    works as well; a flag given here wins over it.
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
            parser.add_argument(flag, dest=name, type=_bool, default=None, help=f"{help_text} [{default}]")
        elif isinstance(default, list):
            parser.add_argument(flag, dest=name, nargs="*", default=None, help=f"{help_text} {default}")
        else:
            parser.add_argument(
                flag, dest=name, type=type(default), default=None, help=f"{help_text} [{default}]"
            )
    ns = parser.parse_args(remove_ros_args(["prog", *argv])[1:])
    overrides = [Parameter(k, value=v) for k, v in vars(ns).items() if v is not None]
    # rclpy.init reads the --ros-args part itself and ignores the rest.
    return overrides, ["prog", *argv]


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


def declare(node, params: dict[str, tuple[object, str]]) -> dict[str, object]:
    """Declare every parameter with its default and return the effective values."""
    return {name: node.declare_parameter(name, default).value for name, (default, _) in params.items()}
