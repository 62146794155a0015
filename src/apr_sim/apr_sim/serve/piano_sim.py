"""piano_sim node: steps the piano env at 20 Hz, publishes hands/keys/goal and /clock, asks the policy.

    piano_sim --song stan [--songs-dir D] [--policy CKPT | --policy-server] [--realtime | --viewer]
              [--record-video out.mp4] [--audio] [--max-steps N] [--seed S] [--namespace /apr]
    piano_sim --ros-args -p song:=stan -p realtime:=true       (every option is a ROS parameter)

The env (``make_env``, reset with ``--seed``) takes the EnvConfig the policy was trained with
(α, lookahead, physics, ...: ``policy_env_config``), read from CKPT's metadata with
``apr_sim.serve.policy_artifact``, or from the metadata a running server announces; the default
EnvConfig, with a log line, when neither records one (or without a policy).

Every control step: residual = the policy server's answer (``--policy CKPT`` starts a
``policy_server`` child process for CKPT in this node's namespace; ``--policy-server`` uses one
already running there), or the IK prior alone (``env.prior_residual()``: zero on the hands, the
pedal following the goal, as evaluation plays the prior) when there is no policy, the reply is
malformed / NaN / wrong-sized, or the server does not answer within ``--policy-timeout`` s. Each
fallback is logged (throttled) and counted; the sim never stops for it. The episode runs in
``apr_sim.env.episode.play``, the loop training's evaluation and the tables use. Without ``--realtime`` (or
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
import subprocess
import sys
import time
from typing import TYPE_CHECKING, Any, Final

import rclpy
from apr_hand.constants import CONTROL_DT
from apr_hand.node_cli import DEFAULT_NAMESPACE, Params, declare, parse_node_args, stop_on_signals
from apr_hand.spec import ARM_JOINTS, HAND_JOINTS, SIDES, prefixed
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float32MultiArray

from apr_hand import topics
from apr_sim.env.episode import play
from apr_sim.serve.policy_client import (
    PolicyClient,
    PolicyStats,
    ServedPolicy,
    policy_env_config,
    start_server,
    stop_process,
    wait_for_server,
)
from apr_sim.serve.sim_messages import (
    CLOCK_TOPIC,
    GOAL_TOPIC,
    KEY_NAMES,
    KEYS_TOPIC,
    STATE_QOS,
    SUSTAIN_NAME,
    SUSTAIN_TOPIC,
    SimState,
    goal_message,
    joint_state,
    read_sim_state,
    sim_stamp,
)

if TYPE_CHECKING:  # MuJoCo is imported only once main() chose its GL backend
    from apr_sim.env.config import EnvConfig
    from apr_sim.env.piano_env import PianoEnv
    from apr_sim.world.songs import Song

PARAMS: Final[Params] = {
    "song": ("stan", "song name or MIDI/PianoMime path"),
    "songs_dir": ("", "folder of songs (PianoMime folders, MIDI files); empty: the bundled ones"),
    "policy": ("", "policy.pt / .pt2: the env takes its training EnvConfig; a policy_server child serves it"),
    "policy_sha256": ("", "with policy: the child server refuses the file unless its SHA-256 is this"),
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
            policy_sha256=str(p["policy_sha256"]) or None,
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
def make_env(song: str | Song, songs_dir: str | None, config: EnvConfig | None = None) -> PianoEnv:
    """The PianoEnv for ``song`` under ``config``: the policy's training EnvConfig
    (``policy_env_config``; None: the defaults). ``run`` resets it with ``--seed``."""
    from apr_sim.env.piano_env import PianoEnv

    return PianoEnv(song, songs_dir=songs_dir, config=config)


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
                server = start_server(args.policy, node, args.policy_sha256)
            else:  # a running server: its info (the policy's metadata) says which env it needs
                ready = wait_for_server(client, None, args.server_wait, log)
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
            ready = wait_for_server(client, server, args.server_wait, log)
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
            from apr_sim.media.render import RenderConfig, VideoRecorder, env_scene_handles

            model, data, key_geoms = env_scene_handles(env)
            recorder = VideoRecorder(args.record_video, model, RenderConfig(), key_geoms, args.audio, dt)

        if args.viewer:
            from apr_sim.media.render import env_scene_handles
            from apr_sim.media.viewer import PassiveViewer, ViewerUnavailableError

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
        stop_process(server)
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
            from apr_sim.media.viewer import display_problem

            problem = display_problem()
        if problem is None and args.record_video and "mujoco" not in sys.modules:
            # MuJoCo fixes its GL backend at import: pick a working one (EGL, else OSMesa) in a child.
            choose = [sys.executable, "-m", "apr_sim.media.render", "--choose-backend"]
            res = subprocess.run(choose, capture_output=True, text=True)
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
