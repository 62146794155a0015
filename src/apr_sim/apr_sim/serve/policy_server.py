"""policy_server node: a TorchScript or torch.export residual policy answering piano_sim's requests.

    policy_server --checkpoint policy.pt [--obs-dim N] [--namespace /apr]
    policy_server --checkpoint policy.pt2
    python -m apr_sim.serve.policy_server --ros-args -p checkpoint:=policy.pt

Loads a ``.pt`` (TorchScript) or ``.pt2`` (torch.export program) with ``apr_sim.serve.policy_artifact``
(apr_sim never imports apr_learning; both files come from ``apr_learning.rl.export``), announces
itself on ``policy/info`` and answers every ``policy/observation`` with a ``policy/action``
(relative to its namespace, default ``/apr``; protocol: ``apr_sim.serve.policy_protocol``). A bad request
(wrong size, NaN, a policy that throws or returns garbage) gets an error reply and a log line; the
node keeps serving. Requests above ``max_rate`` per second (a flood: piano_sim asks once per
control step, 20 Hz in real time) are rejected the same way, without running the policy. Every
rejection is counted by kind (``ProtocolError.kind``); the counts are logged every
``stats_period`` s while there are new ones, and at shutdown.

``--sha256 HEX`` (``-p sha256:=HEX``) pins the policy file: a file with another digest is refused
before torch loads it (docs/security.md).
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import rclpy
from apr_hand.node_cli import DEFAULT_NAMESPACE, Params, declare, parse_node_args, stop_on_signals
from apr_hand.qos import LATCHED_QOS, RELIABLE_QOS
from apr_hand.rate_limit import TokenBucket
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
    RateLimitedError,
    decode_observation,
    encode_action,
    encode_error,
    message_seq,
    validate_action,
)

PARAMS: Params = {
    "checkpoint": ("", "TorchScript policy.pt or torch.export policy.pt2 (apr_learning.rl.export)"),
    "obs_dim": (0, "expected observation size (0: from the checkpoint's metadata)"),
    "sha256": ("", "refuse the checkpoint unless its SHA-256 is this (64 hex digits; empty: no pin)"),
    "max_rate": (1000.0, "requests/s served at most (50x the 20 Hz control rate); more are rejected"),
    "stats_period": (5.0, "seconds between logged rejection counts (only when there are new ones)"),
}
POLICY_ERROR: Final[str] = "policy_error"  # the policy itself threw (not the request's fault)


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


def load_policy(path: str | Path, obs_dim: int | None = None, sha256: str | None = None) -> LoadedPolicy:
    """Load a TorchScript ``.pt`` or torch.export ``.pt2`` policy with ``apr_sim.serve.policy_artifact``;
    ``obs_dim`` overrides the metadata's (and then a file without metadata loads too); ``sha256``
    pins the file's digest."""
    try:
        artifact = policy_artifact.load(path, require_metadata=not obs_dim, sha256=sha256 or None)
    except PolicyArtifactError as exc:
        raise PolicyLoadError(str(exc)) from exc
    return LoadedPolicy(artifact.path, artifact.policy, artifact.metadata, obs_dim or artifact.obs_dim)


def request_limiter(max_rate: float) -> TokenBucket | None:
    """The server's flood limit: ``max_rate`` requests/s with bursts of a tenth of a second (at least
    one request); None (no limit) for ``max_rate`` <= 0."""
    return TokenBucket(max_rate, max(1.0, 0.1 * max_rate)) if max_rate > 0 else None


def rejection_kind(exc: BaseException) -> str:
    """The counter a failed request goes to: the protocol fault's kind, else ``policy_error``."""
    return exc.kind if isinstance(exc, ProtocolError) else POLICY_ERROR


def handle_request(policy: LoadedPolicy, msg: Any) -> tuple[Any, str | None, str | None]:
    """(reply message, rejection kind or None, error text or None) for one request; never raises."""
    try:
        seq = message_seq(msg)
    except Exception:  # noqa: BLE001 - a message without a usable layout still gets a reply
        seq = 0
    try:
        obs = decode_observation(msg, policy.obs_dim)
        return encode_action(seq, policy.act(obs)), None, None
    except Exception as exc:  # a bad request or a throwing policy must never take the server down
        reason = f"{type(exc).__name__}: {exc}"
        return encode_error(seq, reason), rejection_kind(exc), reason


def serve_request(policy: LoadedPolicy, msg: Any) -> tuple[Any, str | None]:
    """(reply message, error text or None) for one observation request; never raises."""
    reply, _kind, reason = handle_request(policy, msg)
    return reply, reason


def counts_text(counts: Counter) -> str:
    """``kind=n, ...`` sorted by kind, or ``none``."""
    return ", ".join(f"{k}={v}" for k, v in sorted(counts.items())) or "none"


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
            policy = load_policy(checkpoint, obs_dim or None, str(p["sha256"]) or None)
        self.policy = policy
        self.served = 0
        self.errors = 0
        self.rejected: Counter = Counter()  # kind -> count
        self.limiter = request_limiter(float(p["max_rate"]))
        self.stats_period = float(p["stats_period"])
        self._logged_errors = 0
        self.action_pub = self.create_publisher(Float32MultiArray, ACTION_TOPIC, REQUEST_QOS)
        self.info_pub = self.create_publisher(String, INFO_TOPIC, LATCHED_QOS)
        self.create_subscription(Float32MultiArray, OBSERVATION_TOPIC, self._on_observation, REQUEST_QOS)
        info = PolicyInfo(str(policy.path), policy.obs_dim, ACTION_DIM, policy.metadata, self.get_name())
        self.info_pub.publish(info.to_msg())
        self.get_logger().info(
            f"serving {policy.path} (obs_dim={policy.obs_dim}, action_dim={ACTION_DIM}) "
            f"on {self.resolve_topic_name(OBSERVATION_TOPIC)}"
        )
        if self.stats_period > 0:
            self.create_timer(self.stats_period, self._log_counts)

    def _on_observation(self, msg: Float32MultiArray) -> None:
        if self.limiter is None or self.limiter.allow(time.monotonic()):
            reply, kind, error = handle_request(self.policy, msg)
        else:  # a flood: answer without running the policy (the client falls back at once)
            exc = RateLimitedError(f"more than {self.limiter.rate:g} requests/s: not served (a flood?)")
            reply, kind, error = (
                encode_error(message_seq(msg), f"{type(exc).__name__}: {exc}"),
                exc.kind,
                str(exc),
            )
        self.action_pub.publish(reply)
        if kind is None:
            self.served += 1
            return
        self.errors += 1
        self.rejected[kind] += 1
        self.get_logger().error(
            f"request {message_seq(msg)} rejected ({kind}): {error}", throttle_duration_sec=1.0
        )

    def _log_counts(self) -> None:
        """The rejection counts so far, when there are new ones (a flood is visible while it lasts)."""
        if self.errors != self._logged_errors:
            self._logged_errors = self.errors
            self.get_logger().warning(
                f"served {self.served} actions, rejected {self.errors} requests: {counts_text(self.rejected)}"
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
        node.get_logger().info(
            f"shutting down after {node.served} actions, {node.errors} rejected requests "
            f"({counts_text(node.rejected)})"
        )
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
