"""piano_sim's policy client: the client half of ``apr_sim.serve.policy_protocol`` (``PolicyClient``),
the policy as ``episode.play`` calls it (``ServedPolicy``: the served residual, or the IK prior's
whenever none comes in time or the env rejects it), the ``policy_server`` child process, and the
EnvConfig a policy was trained with (``policy_env_config``).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Final

import numpy as np
from apr_hand.node_cli import child_ros_args
from apr_hand.qos import LATCHED_QOS
from apr_hand.spec import ACTION_DIM
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Float32MultiArray, String

from apr_sim.serve.policy_protocol import (
    ACTION_TOPIC,
    INFO_TOPIC,
    OBSERVATION_TOPIC,
    BadActionError,
    PolicyInfo,
    ProtocolError,
    decode_action,
    encode_observation,
    message_seq,
)
from apr_sim.serve.sim_messages import STATE_QOS

if TYPE_CHECKING:  # MuJoCo is imported only once piano_sim's main() chose its GL backend
    from apr_sim.env.config import EnvConfig
    from apr_sim.env.piano_env import PianoEnv

MAX_BACKOFF_STEPS: Final[int] = 40  # after repeated timeouts, probe the server every 2 s of sim time


@dataclass
class PolicyStats:
    """How each step's residual was obtained."""

    policy_steps: int = 0
    prior_steps: int = 0
    fallbacks: Counter = field(default_factory=Counter)  # reason kind → count


class PolicyClient:
    """Client half of ``apr_sim.serve.policy_protocol`` on ``node``, spinning ``executor`` while it waits."""

    def __init__(self, node: Node, executor: SingleThreadedExecutor, timeout: float) -> None:
        self.node = node
        self.executor = executor
        self.timeout = timeout
        self.seq = 0
        self.replies: dict[int, Float32MultiArray] = {}
        self.info: PolicyInfo | None = None
        self.backoff = 0  # steps to skip before asking again after a timeout
        self.skip = 0
        self.pub = node.create_publisher(Float32MultiArray, OBSERVATION_TOPIC, STATE_QOS)
        node.create_subscription(Float32MultiArray, ACTION_TOPIC, self._on_action, STATE_QOS)
        node.create_subscription(String, INFO_TOPIC, self._on_info, LATCHED_QOS)

    def _on_action(self, msg: Float32MultiArray) -> None:
        seq = message_seq(msg)
        if seq == self.seq % 2**32:
            self.replies[seq] = msg
        # else: a late reply to a request already given up on, or another client's: ignore it.

    def _on_info(self, msg: String) -> None:
        try:
            self.info = PolicyInfo.from_msg(msg)
        except ProtocolError as exc:
            self.node.get_logger().error(str(exc))

    def connected(self) -> bool:
        """A server is matched on both topics."""
        return self.pub.get_subscription_count() > 0 and self.node.count_publishers(ACTION_TOPIC) > 0

    def wait_for_server(self, timeout: float, alive=lambda: True) -> bool:
        """Spin until a server announced itself and matched (or ``timeout`` s / ``alive()`` false)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and alive():
            if self.info is not None and self.connected():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return self.info is not None and self.connected()

    def request(self, obs: np.ndarray) -> tuple[np.ndarray | None, str | None, str | None]:
        """(action, None, None) or (None, reason kind, message): never raises for server faults."""
        if self.skip > 0:
            self.skip -= 1
            return None, "backoff", "policy server timed out recently: playing the IK prior"
        if not self.connected():
            return None, "no_server", "no policy server is connected: playing the IK prior"
        self.seq += 1
        seq = self.seq % 2**32
        self.replies.clear()
        self.pub.publish(encode_observation(seq, obs))
        deadline = time.monotonic() + self.timeout
        while seq not in self.replies:
            left = deadline - time.monotonic()
            if left <= 0:
                self.backoff = min(MAX_BACKOFF_STEPS, max(1, 2 * self.backoff))
                self.skip = self.backoff
                return (
                    None,
                    "timeout",
                    (
                        f"policy server did not answer request {seq} within {self.timeout:.3f} s "
                        f"(retrying in {self.backoff} steps): playing the IK prior"
                    ),
                )
            self.executor.spin_once(timeout_sec=left)
        self.backoff = 0
        try:
            return decode_action(self.replies.pop(seq), ACTION_DIM), None, None
        except BadActionError as exc:
            return None, "bad_action", f"bad action for request {seq}: {exc}; playing the IK prior"


def start_server(checkpoint: str, node: Node, sha256: str | None = None) -> subprocess.Popen:
    """A ``policy_server`` child process for ``checkpoint`` in ``node``'s namespace (``sha256``: the
    digest it must have, checked by the child before it loads the file)."""
    cmd = [sys.executable, "-m", "apr_sim.serve.policy_server", "--checkpoint", checkpoint]
    if sha256:
        cmd += ["--sha256", sha256]
    cmd += child_ros_args(node)
    return subprocess.Popen(cmd, env=os.environ.copy())


def stop_process(proc: subprocess.Popen | None) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def config_changes(config: EnvConfig) -> str:
    """``config``'s settings that differ from the default EnvConfig, as ``name=value`` (dotted for
    sub-configs), or "the defaults"."""
    from apr_sim.env.config import EnvConfig, env_config_to_dict

    def flat(d: dict, prefix: str = "") -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return out

    have, default = flat(env_config_to_dict(config)), flat(env_config_to_dict(EnvConfig()))
    changed = [f"{k}={v}" for k, v in have.items() if default.get(k) != v]
    return ", ".join(changed) or "the defaults"


def policy_env_config(policy: str | None, served: PolicyInfo | None, log: Any) -> EnvConfig:
    """The EnvConfig the env must have for the run's policy: the one it was trained with, from the
    ``--policy`` file's metadata (``apr_sim.serve.policy_artifact``), else from the metadata a running
    ``--policy-server`` announced (``served``). The default EnvConfig, logged, where neither says."""
    from apr_sim.env.config import EnvConfig
    from apr_sim.serve.policy_artifact import (
        PolicyArtifactError,
        env_config_from_metadata,
        read_metadata,
        records_env_config,
    )

    if policy:
        source = policy
        try:
            meta = read_metadata(policy, required=False)
        except PolicyArtifactError as exc:  # the child server fails on it too (and says so)
            log.error(f"{exc}: the env uses the default EnvConfig")
            return EnvConfig()
    elif served is not None:
        source, meta = f"the policy server's {served.checkpoint}", served.metadata
    else:
        log.warning("no policy server answered: the env uses the default EnvConfig")
        return EnvConfig()
    if not records_env_config(meta):
        log.warning(
            f"{source} records no env settings (env_config): the env uses the default EnvConfig, "
            "which may not be the one it was trained with"
        )
        return EnvConfig()
    try:
        config = env_config_from_metadata(meta)
    except ValueError as exc:
        log.error(f"{source}: its env settings are not a valid EnvConfig ({exc}): the env uses the defaults")
        return EnvConfig()
    log.info(f"env config of {source}: {config_changes(config)}")
    return config


class ServedPolicy:
    """``play()``'s policy here: the policy server's residual for each observation, and the IK
    prior's (``env.prior_residual()``, the pedal following the goal, as evaluation plays it)
    whenever none comes in time or the env would reject it (wrong shape, NaN)."""

    def __init__(self, client: PolicyClient | None, env: PianoEnv, stats: PolicyStats, log: Any) -> None:
        from apr_sim.env.piano_env import ActionError, check_residual  # the env (and MuJoCo) exist by now

        self.client, self.env, self.stats, self.log = client, env, stats, log
        self.check, self.rejected = check_residual, ActionError
        self.step = 0  # actions asked for so far
        self._last_logged: dict[str, float] = {}

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self.step += 1
        if self.client is not None:
            got, kind, why = self.client.request(obs)
            if got is not None:
                try:
                    action = self.check(got)
                except self.rejected as exc:
                    kind, why = "env_rejected", f"env rejected the action ({exc}): playing the IK prior"
                else:
                    self.stats.policy_steps += 1
                    return action
            self.stats.fallbacks[kind] += 1
            # Throttled per kind of fault, so one noisy fault cannot hide another.
            now, key = time.monotonic(), re.sub(r"\d+", "#", why or "")
            if now - self._last_logged.get(key, -1e9) >= 1.0:
                self._last_logged[key] = now
                self.log.error(f"step {self.step}: {why}")
        self.stats.prior_steps += 1
        return self.env.prior_residual()


def wait_for_server(client: PolicyClient, server: subprocess.Popen | None, wait: float, log: Any) -> bool:
    """Wait for the policy server (the child ``server`` while it lives); log why when none came."""
    alive = (lambda: server.poll() is None) if server is not None else (lambda: True)
    if client.wait_for_server(wait, alive):
        return True
    why = f"exited with code {server.poll()}" if server is not None and server.poll() else "no answer"
    log.error(f"policy server not available ({why}) after {wait:.0f} s: playing the IK prior")
    return False
