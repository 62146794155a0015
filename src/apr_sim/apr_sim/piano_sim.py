"""piano_sim node: steps the piano env at 20 Hz, publishes hands/keys/goal and /clock, asks the policy.

    piano_sim --song stan [--songs-dir D] [--policy CKPT | --policy-server] [--realtime | --viewer]
              [--record-video out.mp4] [--audio] [--max-steps N] [--seed S] [--namespace /apr]
    piano_sim --ros-args -p song:=stan -p realtime:=true       (every option is a ROS parameter)

The env (``make_env``, reset with ``--seed``) takes the EnvConfig the policy was trained with
(α, lookahead, physics, ...: ``policy_env_config``), read from CKPT's metadata with
``apr_sim.policy_artifact``, or from the metadata a running server announces; the default
EnvConfig, with a log line, when neither records one (or without a policy).

Every control step: residual = the policy server's answer (``--policy CKPT`` starts a
``policy_server`` child process for CKPT in this node's namespace; ``--policy-server`` uses one
already running there), or the IK prior alone (``env.prior_residual()``: zero on the hands, the
pedal following the goal, as evaluation plays the prior) when there is no policy, the reply is
malformed / NaN / wrong-sized, or the server does not answer within ``--policy-timeout`` s. Each
fallback is logged (throttled) and counted; the sim never stops for it. The episode runs in
``apr_sim.episode.play``, the loop training's evaluation and the tables use. Without ``--realtime`` (or
``--viewer``, MuJoCo's interactive window, which runs in real time) it runs as fast as it can.

Published (all reliable, keep-last 10), names relative to the node's namespace (default ``/apr``),
stamped with **sim time** (0 at reset, + control_dt per step), which also goes out on ``/clock``:
  * ``sim/hands/{left,right}/joint_states`` sensor_msgs/JointState: the 27 arm joints per hand
    (``prefixed(side, ARM_JOINTS)``: 3 forearm slides [m] + 24 Shadow joints [rad]), position + velocity;
  * ``piano/keys`` sensor_msgs/JointState: the 88 key hinges ``key_00`` … ``key_87``
    (position = hinge angle [rad], velocity [rad/s], effort = activation 1.0 pressed / 0.0 not);
  * ``piano/sustain`` sensor_msgs/JointState: one joint ``sustain_pedal``, position = the
    normalised pedal state in [0, 1], effort = activation 1.0 / 0.0;
  * ``piano/goal`` std_msgs/Float32MultiArray [89]: this step's goal keys (88, 0/1) + sustain;
  * ``/clock`` rosgraph_msgs/Clock (parameter ``clock_topic``; ``publish_clock:=false`` to stop it).
"""

from __future__ import annotations

import argparse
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
import rclpy
from apr_hand.constants import CONTROL_DT
from apr_hand.node_cli import (
    DEFAULT_NAMESPACE,
    Params,
    child_ros_args,
    declare,
    parse_node_args,
    stop_on_signals,
)
from apr_hand.qos import LATCHED_QOS, RELIABLE_QOS
from apr_hand.spec import ACTION_DIM, ARM_JOINTS, HAND_JOINTS, SIDES, prefixed
from builtin_interfaces.msg import Time
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float32MultiArray, MultiArrayDimension, String

from apr_hand import topics
from apr_sim.episode import play
from apr_sim.piano_geometry import NUM_KEYS
from apr_sim.policy_protocol import (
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

if TYPE_CHECKING:  # MuJoCo is imported only once main() chose its GL backend
    from apr_sim.config import EnvConfig
    from apr_sim.env import PianoEnv
    from apr_sim.songs import Song

# Relative names: under the node's namespace (DEFAULT_NAMESPACE, or --namespace / __ns:=).
# The sim's hands have their own names: hand_retargeter owns hands/{side}/joint_states.
KEYS_TOPIC: Final[str] = topics.KEYS
SUSTAIN_TOPIC: Final[str] = topics.SUSTAIN
GOAL_TOPIC: Final[str] = topics.GOAL
CLOCK_TOPIC: Final[str] = topics.CLOCK
KEY_NAMES: Final[list[str]] = [f"key_{k:02d}" for k in range(NUM_KEYS)]
SUSTAIN_NAME: Final[str] = "sustain_pedal"
STATE_QOS: Final = RELIABLE_QOS
MAX_BACKOFF_STEPS: Final[int] = 40  # after repeated timeouts, probe the server every 2 s of sim time
PARAMS: Final[Params] = {
    "song": ("stan", "song name or MIDI/PianoMime path"),
    "songs_dir": ("", "folder of songs (PianoMime folders, MIDI files); empty: the bundled ones"),
    "policy": ("", "policy.pt / .pt2: the env takes its training EnvConfig; a policy_server child serves it"),
    "policy_server": (False, "use an already running policy_server in this namespace"),
    "policy_timeout": (0.25, "seconds to wait for each action"),
    "server_wait": (60.0, "seconds to wait for the server at start"),
    "realtime": (False, "pace the sim at 20 Hz wall clock"),
    "viewer": (False, "open MuJoCo's interactive viewer (passive, real time); needs a display"),
    "record_video": ("", "film the performance into this .mp4 (empty: no video)"),
    "audio": (False, "with record_video: add synthesised piano sound"),
    "max_steps": (-1, "stop after N control steps (-1: the whole song)"),
    "seed": (0, "env reset seed"),
    "publish_clock": (True, "publish sim time as rosgraph_msgs/Clock on clock_topic"),
    "clock_topic": (CLOCK_TOPIC, "where sim time goes (absolute /clock is what use_sim_time nodes read)"),
}


# ------------------------------------------------------------------------------------- pure helpers
def sim_stamp(seconds: float) -> Time:
    """builtin_interfaces/Time for a sim time in seconds (rounded to the nanosecond)."""
    sec, nanosec = divmod(round(seconds * 1e9), 1_000_000_000)
    return Time(sec=int(sec), nanosec=int(nanosec))


def joint_state(stamp: Any, names: list[str], position, velocity=(), effort=()) -> JointState:
    """A sensor_msgs/JointState (lists of float; empty velocity/effort stay empty)."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(names)
    msg.position = [float(v) for v in position]
    msg.velocity = [float(v) for v in velocity]
    msg.effort = [float(v) for v in effort]
    return msg


def goal_message(goal_keys: np.ndarray, goal_sustain: float) -> Float32MultiArray:
    """The 89-vector goal (88 keys + sustain) as Float32MultiArray labelled "goal"."""
    values = np.concatenate([np.asarray(goal_keys, dtype=np.float32).reshape(-1), [float(goal_sustain)]])
    msg = Float32MultiArray()
    msg.layout.dim = [MultiArrayDimension(label="goal", size=values.size, stride=values.size)]
    msg.data = values.tolist()
    return msg


@dataclass
class SimState:
    """What one control step publishes (arrays in the documented orders)."""

    arm_q: dict[str, np.ndarray]  # side → (27,) or (24,) without the env's model
    arm_qd: dict[str, np.ndarray]
    key_q: np.ndarray | None  # (88,) hinge angles, None without the model
    key_qd: np.ndarray | None
    key_activation: np.ndarray  # (88,) bool
    sustain_state: float
    sustain_activation: bool
    goal_keys: np.ndarray  # (88,) bool
    goal_sustain: float


def read_sim_state(env: Any, info: dict[str, Any]) -> SimState:
    """Gather the published state from ``env.model``/``env.data`` (scene addresses) and ``info``."""
    model, data = getattr(env, "model", None), getattr(env, "data", None)
    act = np.asarray(info.get("key_activation", np.zeros(NUM_KEYS)), dtype=bool)
    goal = np.asarray(info.get("goal_keys", np.zeros(NUM_KEYS)), dtype=bool)
    if model is not None and data is not None:
        from apr_sim.scene import scene_index, sustain_state

        idx = scene_index(model)
        arm_q = {s: data.qpos[idx.arm_qpos[s]].copy() for s in SIDES}
        arm_qd = {s: data.qvel[idx.arm_dof[s]].copy() for s in SIDES}
        key_q, key_qd = data.qpos[idx.key_qpos].copy(), data.qvel[idx.key_dof].copy()
        pedal = sustain_state(model, data, idx)
    else:  # an env without exposed MuJoCo state: the 24 hand joints of info only
        hj = np.asarray(info["hand_joints"], dtype=float)
        arm_q = {s: hj[i] for i, s in enumerate(SIDES)}
        arm_qd = {s: np.zeros(0) for s in SIDES}
        key_q = key_qd = None
        pedal = float(info.get("sustain_activation", 0.0))
    return SimState(
        arm_q=arm_q,
        arm_qd=arm_qd,
        key_q=key_q,
        key_qd=key_qd,
        key_activation=act,
        sustain_state=float(pedal),
        sustain_activation=bool(info.get("sustain_activation", False)),
        goal_keys=goal,
        goal_sustain=float(info.get("goal_sustain", 0.0)),
    )


# ------------------------------------------------------------------------------------- policy client
@dataclass
class PolicyStats:
    """How each step's residual was obtained."""

    policy_steps: int = 0
    prior_steps: int = 0
    fallbacks: Counter = field(default_factory=Counter)  # reason kind → count


class PolicyClient:
    """Client half of ``apr_sim.policy_protocol`` on ``node``, spinning ``executor`` while it waits."""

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


# ------------------------------------------------------------------------------------- node
class PianoSim(Node):
    """Parameters and publishers of the sim (the stepping loop lives in ``run``)."""

    def __init__(self, overrides: list | None = None) -> None:
        super().__init__("piano_sim", namespace=DEFAULT_NAMESPACE, parameter_overrides=overrides or [])
        self.p = declare(self, PARAMS)
        self.clock_pub = None
        if self.p["publish_clock"]:
            self.clock_pub = self.create_publisher(Clock, str(self.p["clock_topic"]), STATE_QOS)
        self.hand_pubs = {
            s: self.create_publisher(JointState, topics.joint_states(s, topics.SIM_HANDS), STATE_QOS)
            for s in SIDES
        }
        self.keys_pub = self.create_publisher(JointState, KEYS_TOPIC, STATE_QOS)
        self.sustain_pub = self.create_publisher(JointState, SUSTAIN_TOPIC, STATE_QOS)
        self.goal_pub = self.create_publisher(Float32MultiArray, GOAL_TOPIC, STATE_QOS)

    def options(self) -> argparse.Namespace:
        """The parameters as the run's options (empty strings / -1 mean "none")."""
        p = self.p
        return argparse.Namespace(
            song=str(p["song"]),
            songs_dir=str(p["songs_dir"]) or None,
            policy=str(p["policy"]) or None,
            policy_server=bool(p["policy_server"]),
            policy_timeout=float(p["policy_timeout"]),
            server_wait=float(p["server_wait"]),
            realtime=bool(p["realtime"]) or bool(p["viewer"]),
            viewer=bool(p["viewer"]),
            record_video=str(p["record_video"]) or None,
            audio=bool(p["audio"]),
            max_steps=None if int(p["max_steps"]) < 0 else int(p["max_steps"]),
            seed=int(p["seed"]),
        )

    def publish_state(self, st: SimState, sim_time: float) -> None:
        """Publish one control step's clock, hands, keys, pedal and goal, stamped ``sim_time`` s."""
        stamp = sim_stamp(sim_time)
        if self.clock_pub is not None:
            self.clock_pub.publish(Clock(clock=stamp))
        for s in SIDES:
            names = prefixed(s, ARM_JOINTS if st.arm_q[s].size == len(ARM_JOINTS) else HAND_JOINTS)
            self.hand_pubs[s].publish(joint_state(stamp, names, st.arm_q[s], st.arm_qd[s]))
        act = st.key_activation.astype(float)
        key_q = st.key_q if st.key_q is not None else act
        key_qd = st.key_qd if st.key_qd is not None else ()
        self.keys_pub.publish(joint_state(stamp, KEY_NAMES, key_q, key_qd, act))
        self.sustain_pub.publish(
            joint_state(stamp, [SUSTAIN_NAME], [st.sustain_state], (), [float(st.sustain_activation)])
        )
        self.goal_pub.publish(goal_message(st.goal_keys, st.goal_sustain))


# ------------------------------------------------------------------------------------- main loop
def _start_server(checkpoint: str, node: Node) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "apr_sim.policy_server", "--checkpoint", checkpoint, *child_ros_args(node)]
    return subprocess.Popen(cmd, env=os.environ.copy())


def _stop_process(proc: subprocess.Popen | None) -> None:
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
    from apr_sim.config import EnvConfig, env_config_to_dict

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
    ``--policy`` file's metadata (``apr_sim.policy_artifact``), else from the metadata a running
    ``--policy-server`` announced (``served``). The default EnvConfig, logged, where neither says."""
    from apr_sim.config import EnvConfig
    from apr_sim.policy_artifact import (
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


def make_env(song: str | Song, songs_dir: str | None, config: EnvConfig | None = None) -> PianoEnv:
    """The PianoEnv for ``song`` under ``config``: the policy's training EnvConfig
    (``policy_env_config``; None: the defaults). ``run`` resets it with ``--seed``."""
    from apr_sim.env import PianoEnv

    return PianoEnv(song, songs_dir=songs_dir, config=config)


class ServedPolicy:
    """``play()``'s policy here: the policy server's residual for each observation, and the IK
    prior's (``env.prior_residual()``, the pedal following the goal, as evaluation plays it)
    whenever none comes in time or the env would reject it (wrong shape, NaN)."""

    def __init__(self, client: PolicyClient | None, env: PianoEnv, stats: PolicyStats, log: Any) -> None:
        from apr_sim.env import ActionError, check_residual  # the env (and MuJoCo) exist by now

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


def _wait_for_server(client: PolicyClient, server: subprocess.Popen | None, wait: float, log: Any) -> bool:
    """Wait for the policy server (the child ``server`` while it lives); log why when none came."""
    alive = (lambda: server.poll() is None) if server is not None else (lambda: True)
    if client.wait_for_server(wait, alive):
        return True
    why = f"exited with code {server.poll()}" if server is not None and server.poll() else "no answer"
    log.error(f"policy server not available ({why}) after {wait:.0f} s: playing the IK prior")
    return False


def run(node: PianoSim, args: argparse.Namespace, stop: list[bool]) -> int:
    """Build the env, connect the policy, step until the song / --max-steps ends or a signal."""
    log = node.get_logger()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    server: subprocess.Popen | None = None
    recorder = None
    viewer = None
    stats = PolicyStats()
    try:
        client = None
        config = None
        ready = False
        if args.policy or args.policy_server:
            # First: a child server's start-up and DDS discovery overlap the env's construction.
            client = PolicyClient(node, executor, args.policy_timeout)
            if not args.policy_server:
                server = _start_server(args.policy, node)
            else:  # a running server: its info (the policy's metadata) says which env it needs
                ready = _wait_for_server(client, None, args.server_wait, log)
            config = policy_env_config(args.policy, client.info if ready else None, log)
        try:
            env = make_env(args.song, args.songs_dir, config)
        except Exception as exc:  # unknown song, missing assets: their messages say what to do
            log.error(f"cannot build the piano env for song {args.song!r}: {type(exc).__name__}: {exc}")
            return 2
        steps = env.num_steps if args.max_steps is None else min(args.max_steps, env.num_steps)
        dt = float(getattr(getattr(env, "config", None), "control_dt", CONTROL_DT))
        log.info(
            f"song {args.song!r}: {env.num_steps} steps at {1 / dt:.0f} Hz, playing {steps}, "
            f"obs_dim={env.observation_dim}, {'realtime' if args.realtime else 'as fast as possible'}, "
            f"topics under {node.get_namespace()}"
        )

        if server is not None:
            ready = _wait_for_server(client, server, args.server_wait, log)
        if client is not None and ready:
            if client.info.obs_dim is not None and client.info.obs_dim != env.observation_dim:
                log.error(
                    f"policy {client.info.checkpoint} expects obs_dim={client.info.obs_dim} but this env "
                    f"gives {env.observation_dim} (trained for another song/config?): playing the IK prior"
                )
                client = None
            else:
                log.info(f"policy server ready: {client.info.checkpoint} (obs_dim={client.info.obs_dim})")
        if args.record_video:
            from apr_sim.render import RenderConfig, VideoRecorder, env_scene_handles

            model, data, key_geoms = env_scene_handles(env)
            recorder = VideoRecorder(args.record_video, model, RenderConfig(), key_geoms, args.audio, dt)

        if args.viewer:
            from apr_sim.render import env_scene_handles
            from apr_sim.viewer import PassiveViewer, ViewerUnavailableError

            try:
                viewer = PassiveViewer(*env_scene_handles(env)[:2])
            except ViewerUnavailableError as exc:  # the display went away since main() checked it
                log.error(str(exc))
                return 2
            log.info("viewer open: close its window or press Ctrl-C to stop")

        policy = ServedPolicy(client, env, stats, log)
        clock = {"t0": time.monotonic(), "next_tick": 0.0}

        def publish(info: dict[str, Any]) -> None:
            """After the reset and each step: the state on the topics, a video frame, the viewer."""
            node.publish_state(read_sim_state(env, info), policy.step * dt)  # one action per step
            if recorder is not None:
                recorder.add_step(env.data, info)
            if viewer is not None:
                viewer.sync()

        def on_reset(info: dict[str, Any]) -> None:
            publish(info)
            clock["t0"] = clock["next_tick"] = time.monotonic()

        def on_step(info: dict[str, Any]) -> None:
            publish(info)
            if not args.realtime:
                executor.spin_once(timeout_sec=0.0)
                return
            clock["next_tick"] += dt
            while (left := clock["next_tick"] - time.monotonic()) > 0 and not stop[0]:
                executor.spin_once(timeout_sec=left)
            if -left > dt:  # more than a step late: don't try to catch up in a burst
                clock["next_tick"] = time.monotonic()

        def should_stop() -> bool:
            if viewer is not None and not viewer.running():
                log.info("viewer window closed: stopping")
                return True
            return stop[0]

        episode = play(
            env, policy, seed=args.seed, max_steps=steps, on_reset=on_reset, on_step=on_step,
            should_stop=should_stop,
        )  # fmt: skip
        wall, step = time.monotonic() - clock["t0"], episode.num_steps
        reasons = ", ".join(f"{k}={v}" for k, v in sorted(stats.fallbacks.items())) or "none"
        log.info(
            f"played {step} steps in {wall:.2f} s ({step / max(wall, 1e-9):.1f} steps/s): "
            f"policy_steps={stats.policy_steps} prior_steps={stats.prior_steps} fallbacks: {reasons}"
        )
        return 0
    finally:
        if recorder is not None:
            path = recorder.close()
            fps = recorder.num_frames / max(recorder.render_seconds, 1e-9)
            log.info(f"video {path}: {recorder.num_frames} frames (render {fps:.1f} fps)")
        if viewer is not None:
            viewer.close()
        _stop_process(server)
        executor.remove_node(node)


def check_options(args: argparse.Namespace) -> str | None:
    """What is wrong with a combination of options (and how to fix it), or None."""
    if args.audio and not args.record_video:
        return "--audio (audio:=true) needs --record-video OUT.mp4"
    if args.viewer and args.record_video:
        return "--viewer and --record-video cannot share one process (two GL backends): film a second run"
    if args.policy and args.policy_server:
        return "give either --policy CKPT (start a server) or --policy-server (use a running one), not both"
    return None


def main(argv: list[str] | None = None) -> int:
    """CLI entry point: run the sim until the song ends, --max-steps, Ctrl-C or SIGTERM."""
    overrides, ros_argv = parse_node_args("piano_sim", __doc__.split("\n")[0], PARAMS, argv)
    rclpy.init(args=ros_argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    node = None
    try:
        node = PianoSim(overrides)
        args = node.options()
        problem = check_options(args)
        if problem is None and args.viewer:
            from apr_sim.viewer import display_problem

            problem = display_problem()
        if problem is None and args.record_video and "mujoco" not in sys.modules:
            # MuJoCo fixes its GL backend at import: pick a working one (EGL, else OSMesa) in a child.
            res = subprocess.run(
                [sys.executable, "-m", "apr_sim.render", "--choose-backend"], capture_output=True, text=True
            )
            if res.returncode != 0:
                problem = res.stderr.strip().splitlines()[-1] if res.stderr else "no GL backend"
            else:
                os.environ["MUJOCO_GL"] = res.stdout.strip()
        if problem is not None:
            print(f"piano_sim: error: {problem}", file=sys.stderr, flush=True)
            return 2
        return run(node, args, stop)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
