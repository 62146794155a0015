"""policy_server node: a TorchScript or torch.export residual policy answering piano_sim's requests.

    policy_server --checkpoint policy.pt [--obs-dim N] [--namespace /apr]
    policy_server --checkpoint policy.pt2
    python -m apr_sim.serve.policy_server --ros-args -p checkpoint:=policy.pt

Loads a ``.pt`` (TorchScript) or ``.pt2`` (torch.export program) with ``apr_sim.serve.policy_artifact``
(apr_sim never imports apr_learning; both files come from ``apr_learning.rl.export``), announces
itself on ``policy/info`` and answers every ``policy/observation`` with a ``policy/action``
(relative to its namespace, default ``/apr``; protocol: ``apr_sim.serve.policy_protocol``). A bad request
(wrong size, NaN, a policy that throws or returns garbage) gets an error reply and a log line; the
node keeps serving.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from apr_hand.node_cli import DEFAULT_NAMESPACE, Params, declare, parse_node_args, stop_on_signals
from apr_hand.qos import LATCHED_QOS, RELIABLE_QOS
from apr_hand.spec import ACTION_DIM
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float32MultiArray, String

from apr_sim.serve import policy_artifact
from apr_sim.serve.policy_artifact import PolicyArtifactError
from apr_sim.serve.policy_artifact import extra_file_names as extra_file_names  # re-exported (tests, callers)
from apr_sim.serve.policy_protocol import (
    ACTION_TOPIC,
    INFO_TOPIC,
    OBSERVATION_TOPIC,
    BadActionError,
    PolicyInfo,
    ProtocolError,
    decode_observation,
    encode_action,
    encode_error,
    message_seq,
    validate_action,
)

PARAMS: Params = {
    "checkpoint": ("", "TorchScript policy.pt or torch.export policy.pt2 (apr_learning.rl.export)"),
    "obs_dim": (0, "expected observation size (0: from the checkpoint's metadata)"),
}


class PolicyLoadError(PolicyArtifactError):
    """The checkpoint cannot be loaded as a policy (the message says why and what to do)."""


@dataclass
class LoadedPolicy:
    """A served policy: raw observation float32[obs_dim] → residual float32[47]."""

    path: Path
    module: Any
    metadata: dict[str, Any] = field(default_factory=dict)
    obs_dim: int | None = None

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The validated residual for one observation (``BadActionError`` when the output is unusable)."""
        if self.obs_dim is not None and np.shape(obs) != (self.obs_dim,):
            raise ProtocolError(
                f"observation has shape {np.shape(obs)}, the policy expects ({self.obs_dim},)"
            )
        try:
            action = policy_artifact.act(self.module, obs)
        except TypeError as exc:
            raise BadActionError(str(exc)) from exc
        return validate_action(action, ACTION_DIM)


def load_policy(path: str | Path, obs_dim: int | None = None) -> LoadedPolicy:
    """Load a TorchScript ``.pt`` or torch.export ``.pt2`` policy with ``apr_sim.serve.policy_artifact``;
    ``obs_dim`` overrides the metadata's (and then a file without metadata loads too)."""
    try:
        artifact = policy_artifact.load(path, require_metadata=not obs_dim)
    except PolicyArtifactError as exc:
        raise PolicyLoadError(str(exc)) from exc
    return LoadedPolicy(artifact.path, artifact.policy, artifact.metadata, obs_dim or artifact.obs_dim)


def serve_request(policy: LoadedPolicy, msg: Any) -> tuple[Any, str | None]:
    """(reply message, error text or None) for one observation request; never raises."""
    seq = message_seq(msg)
    try:
        obs = decode_observation(msg, policy.obs_dim)
        return encode_action(seq, policy.act(obs)), None
    except Exception as exc:  # a bad request or a throwing policy must never take the server down
        reason = f"{type(exc).__name__}: {exc}"
        return encode_error(seq, reason), reason


REQUEST_QOS = RELIABLE_QOS


class PolicyServer(Node):
    """Subscribes to observations, publishes actions (or error replies); announces itself on info.

    Parameters: ``checkpoint`` (``.pt`` / ``.pt2`` path), ``obs_dim`` (0: from the checkpoint's metadata).
    Pass ``policy`` to serve an already loaded one (then the parameters are informational).
    """

    def __init__(self, policy: LoadedPolicy | None = None, overrides: list | None = None) -> None:
        super().__init__("policy_server", namespace=DEFAULT_NAMESPACE, parameter_overrides=overrides or [])
        p = declare(self, PARAMS)
        checkpoint, obs_dim = str(p["checkpoint"]), int(p["obs_dim"])
        if policy is None:
            if not checkpoint:
                raise PolicyLoadError(
                    "no checkpoint given: --checkpoint PATH or --ros-args -p checkpoint:=PATH"
                )
            policy = load_policy(checkpoint, obs_dim or None)
        self.policy = policy
        self.served = 0
        self.errors = 0
        self.action_pub = self.create_publisher(Float32MultiArray, ACTION_TOPIC, REQUEST_QOS)
        self.info_pub = self.create_publisher(String, INFO_TOPIC, LATCHED_QOS)
        self.create_subscription(Float32MultiArray, OBSERVATION_TOPIC, self._on_observation, REQUEST_QOS)
        info = PolicyInfo(str(policy.path), policy.obs_dim, ACTION_DIM, policy.metadata, self.get_name())
        self.info_pub.publish(info.to_msg())
        self.get_logger().info(
            f"serving {policy.path} (obs_dim={policy.obs_dim}, action_dim={ACTION_DIM}) "
            f"on {self.resolve_topic_name(OBSERVATION_TOPIC)}"
        )

    def _on_observation(self, msg: Float32MultiArray) -> None:
        reply, error = serve_request(self.policy, msg)
        self.action_pub.publish(reply)
        if error is None:
            self.served += 1
        else:
            self.errors += 1
            self.get_logger().error(
                f"request {message_seq(msg)} rejected: {error}", throttle_duration_sec=1.0
            )


def main(argv: list[str] | None = None) -> int:
    """CLI entry point: load the checkpoint, serve until Ctrl-C / SIGTERM."""
    overrides, ros_argv = parse_node_args("policy_server", __doc__.split("\n")[0], PARAMS, argv)
    import torch

    torch.set_num_threads(1)  # one request at a time: more threads only contend with the sim
    rclpy.init(args=ros_argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    try:
        node = PolicyServer(overrides=overrides)
    except PolicyLoadError as exc:
        print(f"policy_server: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop[0] and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    finally:
        node.get_logger().info(f"shutting down after {node.served} actions, {node.errors} rejected requests")
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
