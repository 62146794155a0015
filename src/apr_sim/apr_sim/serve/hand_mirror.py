"""hand_mirror node: play the simulated piano with your own hands (live mirror, with sound).

    hand_mirror [--scale 1.0] [--audio auto|live|wav|off] [--out out/mirror] [--namespace /apr]
    hand_mirror --ros-args -p scale:=1.2 -p audio:=wav          (every option is a ROS parameter)

Subscribes (relative names, default namespace ``/apr``) to the retargeted ``hands/{side}/joint_states``
(``hand_retargeter``) and the tracked ``hands/{side}/skeleton`` (``quest_bridge`` / ``capture_replay``);
with ``retarget:=inline`` to the skeletons only, retargeting them in this process with the same
``StreamRetargeter`` and parameters as ``hand_retargeter`` (one hop and one process fewer: on a
2-core machine beside a headset page that is the difference, see docs/mirror.md),
and steps the MuJoCo piano world (``apr_sim.world.env_model``: 88 keys, two Shadow Hands on 3-slide
forearms) at its 5 ms timestep, paced (``pace``) to the wall clock, or to the capture stamps of the
inputs for a replay (``pace:=input``: the sim never runs ahead of the data nor drops time, so a replay
plays the same on a slow or busy machine as on a fast one; every input applies at its own stamp):

* each hand's 20 actuators follow the retargeted angles (tendon actuators ``A_{F}J0``: J1 + J2);
* its forearm slides follow the wrist, mapped into the keyboard frame by the calibration
  (``apr_sim.serve.mirror_calibration``): at start, and after a message on ``mirror/calibrate``
  (std_msgs/Empty) or Enter in the terminal, both hands held still for ``calibration_s`` where they
  would rest on the keys give the pose that maps to the sim's rest position (``rest_x``,
  ``left_rest_y``, ``right_rest_y``, ``rest_z``); ``scale`` multiplies the motion, and the forearm
  moves at most ``max_forearm_speed`` m/s (a hand found again far away glides there);
* a hand whose skeleton is untracked or stale, or whose joint states stopped (the retargeter drops
  invalid frames), is held where it is (its targets frozen) and the log says so; it follows again
  when both streams are back.

Published (reliable, keep-last 10) at ``publish_hz``, stamped with the capture stamp of the newest
hand frame applied (so ``now − stamp`` is the input-to-output latency; ROS time before any):
  * ``piano/keys``, ``piano/sustain`` as ``piano_sim`` (effort = activation);
  * ``sim/hands/{side}/joint_states``: the 27 arm joints of the sim hand, as ``piano_sim``;
  * ``piano/notes`` sensor_msgs/JointState, one message per control tick with key events: ``name`` =
    ``key_NN``, ``position`` = MIDI note number, ``velocity`` = MIDI velocity (0 = note-off),
    ``effort`` = 1.0 note-on / 0.0 note-off.

Sound (``audio``): ``live`` plays the events through a fluidsynth child on the audio device;
``wav`` renders the MIDI file to ``<stem>.wav`` at the end; ``auto`` = live when a device is found,
else wav. The performance always goes to ``<out>/<stem>.mid``, rewritten atomically every
``midi_flush_s`` s and at exit, so Ctrl-C / SIGTERM (and even a crash, up to the last flush) leaves a
valid MIDI file.
"""

from __future__ import annotations

import heapq
import sys
import time
from collections.abc import Callable
from typing import Final

import numpy as np
import rclpy
from apr_hand.node_cli import DEFAULT_NAMESPACE, Params, declare, parse_node_args, stop_on_signals
from apr_hand.openxr import WRIST
from apr_hand.qos import LATCHED_QOS, sensor_qos
from apr_hand.skeleton_cdr import SkeletonDecodeError, SkeletonFrame, decode_skeleton
from apr_hand.spec import ARM_JOINTS, HAND_JOINTS, SIDES, prefixed
from apr_retarget.hand_retargeter import PARAMS as RETARGETER_PARAMS
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Empty, String

from apr_hand import topics
from apr_msgs.msg import HandSkeleton
from apr_sim.media.live_synth import AUDIO_MODES
from apr_sim.media.note_events import key_edges, midi_pitch
from apr_sim.serve.mirror_calibration import (
    Calibration,
    CalibrationError,
    StillnessWindow,
    forearm_target,
    rate_limit,
    slide_bounds,
)
from apr_sim.serve.mirror_control import HandGate, MirrorInputError, hand_controls, joint_vector
from apr_sim.serve.mirror_loop import run
from apr_sim.serve.sim_messages import KEY_NAMES, STATE_QOS, SUSTAIN_NAME, joint_state
from apr_sim.serve.sim_view import view_message
from apr_sim.world.forearm import FOREARM_SLIDES

NOTES_TOPIC: Final[str] = topics.NOTES
CALIBRATE_TOPIC: Final[str] = topics.MIRROR_CALIBRATE
HEADINGS: Final[tuple[str, ...]] = ("hands", "frame")
PACES: Final[tuple[str, ...]] = ("wall", "input")
RETARGET_MODES: Final[tuple[str, ...]] = ("node", "inline")
EXECUTORS: Final[tuple[str, ...]] = ("single", "events")
INLINE_RETARGET_PARAMS: Final[tuple[str, ...]] = ("wrist_attenuation", "wrist_reference", "thumb_split")
# pace:=input queues the inputs until the sim's clock reaches their stamps: a deep history, so a burst
# that arrives while the sim catches up is kept, not overwritten (best effort matches any publisher).
MAX_PENDING_INPUTS: Final[int] = 20_000  # pace:=input: about a minute of four 90 Hz streams
INPUT_PACED_QOS: Final[QoSProfile] = sensor_qos(1000)

PARAMS: Final[Params] = {
    "scale": (1.0, "forearm displacement per wrist displacement (1.0: your hands' own motion)"),
    "heading": ("hands", f"player heading at calibration, one of {HEADINGS}: from the line through both "
                         "wrists, or facing the tracking frame's +x"),
    "calibration_s": (0.5, "hold both hands still this long (s) to calibrate"),
    "calibration_tolerance": (0.02, "how still (m): each wrist stays within this of its mean"),
    "rest_x": (0.06, "forearm slide tx (m, + toward the player) the calibration pose maps to"),
    "rest_z": (-0.05, "forearm slide tz (m, + up) the calibration pose maps to (fingertips over the keys)"),
    "left_rest_y": (0.0, "left forearm slide ty (m, along the keyboard) the calibration pose maps to"),
    "right_rest_y": (0.0, "right forearm slide ty (m, along the keyboard) the calibration pose maps to"),
    "max_forearm_speed": (0.5, "forearm target speed limit (m/s)"),
    "forearm_slides": ("wide", f"the sim's forearm slides, one of {FOREARM_SLIDES}: wide (room for a "
                               "player's wrist) or pianomime (the training world: 4 cm of height only)"),
    "stale_s": (0.25, "an input older than this (s) counts as lost: the hand is held"),
    "pace": ("wall", f"what paces the sim, one of {PACES}: wall = real time (live play; a late tick drops "
                     "the lost time); input = the capture stamps of the retargeted joint states (replays: "
                     "no time dropped, the same performance on any machine; stale_s is in capture time)"),
    "control_dt": (0.005, "control period (s): forearm targets, gating, key events; physics steps at the "
                          "model's 5 ms timestep; joint angles apply as they arrive"),
    "publish_hz": (50.0, "rate of piano/keys, piano/sustain and sim/hands/*/joint_states"),
    "audio": ("auto", f"sound, one of {AUDIO_MODES}: auto = live with an audio device, else a WAV"),
    "audio_driver": ("", "fluidsynth audio driver (alsa, pulseaudio, pipewire, file, ...); empty: found"),
    "soundfont": ("", "General-MIDI .sf2 (empty: $APR_SOUNDFONT, else Debian's FluidR3_GM)"),
    "velocity": (80, "MIDI velocity of every note (1..127)"),
    "out": ("out/mirror", "folder of the performance files (MIDI, WAV)"),
    "name": ("", "file stem of the performance (empty: mirror-YYYYmmdd-HHMMSS)"),
    "midi_flush_s": (2.0, "rewrite the MIDI file (atomically) this often while playing (s)"),
    "viewer": (False, "open MuJoCo's interactive viewer on the sim (needs a display)"),
    "max_seconds": (-1.0, "stop after this long (s; -1: until Ctrl-C / SIGTERM)"),
    "stats_file": ("", "write the run's statistics as JSON here at exit (empty: none)"),
    "input_prefix": (topics.HANDS, "inputs are <prefix>/<side>/joint_states and <prefix>/<side>/skeleton"),
    "executor": ("single", f"the loop's rclpy executor, one of {EXECUTORS}: single = SingleThreadedExecutor; "
                           "events = rclpy.experimental.EventsExecutor (C++; 0.42 -> 0.32 of a core "
                           "here at 144 skeletons a second)"),
    "retarget": ("node", f"who retargets the skeletons, one of {RETARGET_MODES}: node = hand_retargeter "
                         "(its joint_states topics); inline = this process (skeleton topics only)"),
    # retarget:=inline: hand_retargeter's own parameters, defaults and help (one definition)
    **{k: (v, f"retarget:=inline: {h}") for k, (v, h) in RETARGETER_PARAMS.items()
       if k in INLINE_RETARGET_PARAMS},
}  # fmt: skip


class HandMirror(Node):
    """Inputs, outputs and the physics of the mirror; ``run`` paces its control ticks
    (``apply_inputs`` then ``step_physics``) to the wall clock, or with ``pace:=input`` to the inputs'
    capture stamps (``input_tick_due`` / ``advance_clock``)."""

    def __init__(self, overrides: list | None = None) -> None:
        super().__init__("hand_mirror", namespace=DEFAULT_NAMESPACE, parameter_overrides=overrides or [])
        self.p = p = declare(self, PARAMS)
        self._check_params()
        import mujoco

        from apr_sim.world.env_model import PhysicsConfig, env_model
        from apr_sim.world.scene import scene_index

        self._mj = mujoco
        self.slides = str(p["forearm_slides"])
        self.model = env_model(PhysicsConfig(forearm_slides=self.slides))
        self.data = mujoco.MjData(self.model)
        self.idx = scene_index(self.model)
        self.n_sub = max(1, round(float(p["control_dt"]) / self.model.opt.timestep))
        self.dt = self.n_sub * self.model.opt.timestep
        self._dt_ns = round(self.dt * 1e9)  # pace:=input advances the clock in these steps
        self.ctrl_lo, self.ctrl_hi = self.model.actuator_ctrlrange.T.copy()
        self.rest = {
            s: np.array([float(p["rest_x"]), float(p[f"{s}_rest_y"]), float(p["rest_z"])]) for s in SIDES
        }
        self.forearm_cmd = {s: self.rest[s].copy() for s in SIDES}
        for s in SIDES:  # start at rest: slides at the rest position, hand joints at 0 (clipped)
            arm = self.idx.arm_qpos[s]
            self.data.qpos[arm[:3]] = self.rest[s]
            acts = self.idx.hand_actuators[s]
            self.data.ctrl[acts[:3]] = self.rest[s]
            self.data.ctrl[acts[3:]] = np.clip(0.0, self.ctrl_lo[acts[3:]], self.ctrl_hi[acts[3:]])
        mujoco.mj_forward(self.model, self.data)
        # where the sim's wrists are at the rest pose: the placement maps them onto the player's
        self.rest_wrists = {s: self.data.xpos[self.model.body(f"{s[0]}h_wrist").id].copy() for s in SIDES}

        # the actuator matrix is built now, not in the first tick that follows a hand (60 ms)
        hand_controls(np.zeros(len(HAND_JOINTS)))
        self.gates = {s: HandGate(float(p["stale_s"])) for s in SIDES}
        self.windows = {
            s: StillnessWindow(float(p["calibration_s"]), float(p["calibration_tolerance"])) for s in SIDES
        }
        self.calibration: Calibration | None = None
        self.joints: dict[str, tuple[np.ndarray, int] | None] = {s: None for s in SIDES}  # (q, stamp ns)
        self.wrist: dict[str, tuple[np.ndarray, int] | None] = {s: None for s in SIDES}
        self.applied_stamp_ns: int | None = None
        self.counts = {"joint_frames": 0, "skeleton_frames": 0, "rejected": 0, "calibrations": 0}
        self.holds = {s: 0 for s in SIDES}
        self.input_age: list[float] = []  # s: wall now − capture stamp of each newly applied frame
        self._last_applied = {s: -1 for s in SIDES}
        self.following = {s: False for s in SIDES}
        # pace:=input: the sim's clock (capture ns), the newest joint-state stamp (how far it may run),
        # and the inputs not yet reached, in stamp order: (stamp ns, arrival count, take(now))
        self.input_paced = p["pace"] == "input"
        self.clock_ns: int | None = None
        self.horizon_ns: int | None = None
        self._pending: list[tuple[int, int, Callable[[float], None]]] = []
        self._arrivals = 0
        input_qos = INPUT_PACED_QOS if self.input_paced else qos_profile_sensor_data

        prefix = str(p["input_prefix"])
        self.input_topics = []
        self.retargeters = self._inline_retargeters() if p["retarget"] == "inline" else None
        for s in SIDES:
            jt, st = topics.joint_states(s, prefix), topics.skeleton(s, prefix)
            if self.retargeters is None:
                self.input_topics.append(jt)
                self.create_subscription(JointState, jt, lambda m, s=s: self._on_joints(s, m), input_qos)
            self.input_topics.append(st)
            # raw: decoded in numpy (apr_hand.skeleton_cdr), 7 µs a frame instead of rclpy's 550
            self.create_subscription(
                HandSkeleton, st, lambda m, s=s: self._on_skeleton(s, m), input_qos, raw=True
            )
        self.create_subscription(Empty, CALIBRATE_TOPIC, lambda _m: self.recalibrate("mirror/calibrate"), 10)
        self.keys_pub = self.create_publisher(JointState, topics.KEYS, STATE_QOS)
        self.sustain_pub = self.create_publisher(JointState, topics.SUSTAIN, STATE_QOS)
        self.notes_pub = self.create_publisher(JointState, NOTES_TOPIC, STATE_QOS)
        self.hand_pubs = {
            s: self.create_publisher(JointState, topics.joint_states(s, topics.SIM_HANDS), STATE_QOS)
            for s in SIDES
        }
        self.arm_names = {s: prefixed(s, ARM_JOINTS) for s in SIDES}
        self._seen_publisher: set[str] = set()
        # the view model a headset page draws the sim from (latched: a late page gets it too)
        self.view_pub = self.create_publisher(String, topics.MIRROR_VIEW, LATCHED_QOS)
        self.publish_view()

    # ------------------------------------------------------------------------------ inputs
    def _check_params(self) -> None:
        p = self.p
        problems = []
        if p["heading"] not in HEADINGS:
            problems.append(f"heading must be one of {HEADINGS}, got {p['heading']!r}")
        if p["pace"] not in PACES:
            problems.append(f"pace must be one of {PACES}, got {p['pace']!r}")
        if p["executor"] not in EXECUTORS:
            problems.append(f"executor must be one of {EXECUTORS}, got {p['executor']!r}")
        if p["retarget"] not in RETARGET_MODES:
            problems.append(f"retarget must be one of {RETARGET_MODES}, got {p['retarget']!r}")
        if p["audio"] not in AUDIO_MODES:
            problems.append(f"audio must be one of {AUDIO_MODES}, got {p['audio']!r}")
        for name in ("scale", "calibration_s", "calibration_tolerance", "max_forearm_speed", "stale_s",
                     "control_dt", "publish_hz", "midi_flush_s"):  # fmt: skip
            if not float(p[name]) > 0:
                problems.append(f"{name} must be > 0, got {p[name]}")
        slides = str(p["forearm_slides"])
        if slides not in FOREARM_SLIDES:
            problems.append(f"forearm_slides must be one of {FOREARM_SLIDES}, got {slides!r}")
        else:  # rest_x and rest_z: the same range on both sides
            for name, axis, side in (("rest_x", 0, "left"), ("rest_z", 2, "left"),
                                     ("left_rest_y", 1, "left"), ("right_rest_y", 1, "right")):  # fmt: skip
                low, high = slide_bounds(side, slides)
                if not low[axis] <= float(p[name]) <= high[axis]:
                    span = f"[{low[axis]:.4g}, {high[axis]:.4g}] m"
                    problems.append(f"{name} must be within the forearm slide's range {span}, got {p[name]}")
        if not 1 <= int(p["velocity"]) <= 127:
            problems.append(f"velocity must be in 1..127, got {p['velocity']}")
        if problems:
            raise ValueError("; ".join(problems))

    def _inline_retargeters(self) -> dict:
        """retarget:=inline: one ``StreamRetargeter`` a hand, set up as ``hand_retargeter`` sets its own."""
        from apr_retarget.hand_retargeter import stream_retargeters

        p = self.p
        return stream_retargeters(
            float(p["wrist_attenuation"]), str(p["wrist_reference"]), str(p["thumb_split"])
        )

    def _stamp_ns(self, header) -> int:
        return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)

    def now(self) -> float:
        """The mirror's time (s): monotonic wall time, or with ``pace:=input`` the sim's clock in
        capture time (gates, staleness and the calibration window all read this)."""
        if self.input_paced:
            return (self.clock_ns or 0) * 1e-9
        return time.monotonic()

    def _arrive(self, stamp_ns: int, take: Callable[[float], None]) -> None:
        """Take an input now (wall pace), or queue it until the sim's clock reaches its stamp."""
        if not self.input_paced:
            take(time.monotonic())
            return
        if self.clock_ns is None:
            self.clock_ns = stamp_ns  # the sim's clock starts at the first input's stamp
        self._arrivals += 1
        heapq.heappush(self._pending, (stamp_ns, self._arrivals, take))
        if len(self._pending) > MAX_PENDING_INPUTS:  # skeletons but no joint states: bounded memory
            heapq.heappop(self._pending)
            self.counts["dropped_unpaced"] = self.counts.get("dropped_unpaced", 0) + 1
            self.get_logger().warning(
                "pace:=input: no retargeted joint states move the sim's clock on (is hand_retargeter "
                "running in this namespace?); dropping the oldest queued input",
                throttle_duration_sec=5.0,
            )

    def input_tick_due(self) -> bool:
        """pace:=input: whether the retargeted joint states reach past the next tick, so it may run."""
        return (
            self.clock_ns is not None
            and self.horizon_ns is not None
            and (self.horizon_ns >= self.clock_ns + self._dt_ns)
        )

    def advance_clock(self) -> None:
        """pace:=input: one control period on, taking every queued input stamped up to the new time."""
        self.clock_ns += self._dt_ns
        while self._pending and self._pending[0][0] <= self.clock_ns:
            stamp_ns, _, take = heapq.heappop(self._pending)
            take(stamp_ns * 1e-9)

    def _on_joints(self, side: str, msg: JointState) -> None:
        try:
            q = joint_vector(side, list(msg.name), list(msg.position))
        except MirrorInputError as exc:
            self.counts["rejected"] += 1
            self.get_logger().warning(f"ignoring a {side} joint state: {exc}", throttle_duration_sec=5.0)
            return
        self._joints_in(side, q, self._stamp_ns(msg.header))

    def _retarget_inline(self, side: str, msg: SkeletonFrame) -> None:
        """retarget:=inline: what hand_retargeter would publish for this skeleton, taken directly
        (an invalid frame gives none, as there)."""
        from apr_retarget.errors import InvalidFrameError, RetargetInputError
        from apr_retarget.hand_retargeter import retarget_frame

        try:
            q, _ = retarget_frame(self.retargeters[side], side, msg)
        except InvalidFrameError:
            return
        except RetargetInputError:  # NaN poses in a frame marked valid
            self.counts["rejected"] += 1
            return
        self._joints_in(side, q, msg.stamp_ns)

    def _joints_in(self, side: str, q: np.ndarray, stamp: int) -> None:
        if self.input_paced:
            self.horizon_ns = max(self.horizon_ns or stamp, stamp)
        self._arrive(stamp, lambda now: self._take_joints(side, q, stamp, now))

    def _take_joints(self, side: str, q: np.ndarray, stamp: int, now: float) -> None:
        self.joints[side] = (q, stamp)
        self.gates[side].on_joints(now)
        self.counts["joint_frames"] += 1
        # A followed hand takes the new angles at once: the next physics step uses them.
        if self.following[side] and self.gates[side].problem(now, self.calibration is not None) is None:
            self._apply_joints(side)

    def _on_skeleton(self, side: str, raw: bytes) -> None:
        try:
            msg = decode_skeleton(raw)
        except SkeletonDecodeError as exc:
            self.counts["rejected"] += 1
            self.get_logger().warning(f"ignoring a {side} skeleton: {exc}", throttle_duration_sec=5.0)
            return
        wrist = msg.positions[WRIST]
        ok = msg.tracked and bool(msg.valid[WRIST]) and bool(np.all(np.isfinite(wrist)))
        ok = ok and msg.handedness == SIDES.index(side)
        stamp = msg.stamp_ns
        self._arrive(stamp, lambda now: self._take_skeleton(side, wrist, ok, stamp, now))
        if self.retargeters is not None:
            self._retarget_inline(side, msg)

    def _take_skeleton(self, side: str, wrist: np.ndarray, ok: bool, stamp: int, now: float) -> None:
        self.counts["skeleton_frames"] += 1
        self.gates[side].on_skeleton(now, ok)
        if not ok:
            self.windows[side].clear()
            return
        self.wrist[side] = (wrist, stamp)
        if self.calibration is None:
            self.windows[side].add(now, wrist)

    def recalibrate(self, why: str) -> None:
        """Forget the calibration: both hands are held until a new resting pose is taken."""
        self.calibration = None
        for w in self.windows.values():
            w.clear()
        self.publish_view()
        self.get_logger().info(
            f"recalibrating ({why}): rest both hands as on the keys and hold still for "
            f"{self.p['calibration_s']} s"
        )

    def _try_calibrate(self) -> None:
        rest = {s: self.windows[s].resting() for s in SIDES}
        if any(r is None for r in rest.values()):
            return
        try:
            self.calibration = Calibration.from_wrists(rest, self.p["heading"] == "hands")
        except CalibrationError as exc:
            self.get_logger().error(f"cannot calibrate: {exc}", throttle_duration_sec=5.0)
            for w in self.windows.values():
                w.clear()
            return
        self.counts["calibrations"] += 1
        for s in SIDES:
            self.forearm_cmd[s] = self.data.qpos[self.idx.arm_qpos[s][:3]].copy()
        self.publish_view()
        self.get_logger().info(
            f"calibrated: heading {np.degrees(self.calibration.heading):+.1f} deg, wrists "
            f"L {np.round(rest['left'], 3).tolist()} R {np.round(rest['right'], 3).tolist()} -> the sim's "
            f"rest pose; play! (recalibrate: Enter here, or a message on {CALIBRATE_TOPIC})"
        )

    def check_publishers(self) -> None:
        """Log each input topic the first time a publisher shows up on it."""
        for t in self.input_topics:
            if t not in self._seen_publisher and self.count_publishers(t) > 0:
                self._seen_publisher.add(t)
                self.get_logger().info(f"found a publisher on {topics.absolute(t, self.get_namespace())}")

    def waiting_for(self) -> list[str]:
        """What the mirror still waits for, in words (empty: playing)."""
        now = self.now()
        out = []
        for s in SIDES:
            why = self.gates[s].problem(now, True)
            if why is not None:
                out.append(f"{s} hand: {why}")
        missing = [t for t in self.input_topics if t not in self._seen_publisher]
        for kind, who in (
            ("joint_states", "hand_retargeter"),
            ("skeleton", "quest_bridge or capture_replay"),
        ):
            names = [topics.absolute(t, self.get_namespace()) for t in missing if t.endswith(kind)]
            if names:
                out.append(f"no publisher on {', '.join(names)} (start {who} in this namespace)")
        if self.calibration is None and not out:
            out.append("calibration: rest both hands as on the keys and hold still")
        return out

    # ------------------------------------------------------------------------------ one control step
    def _apply_joints(self, side: str) -> None:
        """The hand's 20 actuator targets from its newest joint state (once per frame)."""
        q, stamp = self.joints[side]
        if stamp == self._last_applied[side]:
            return
        acts = self.idx.hand_actuators[side][3:]
        self.data.ctrl[acts] = np.clip(hand_controls(q), self.ctrl_lo[acts], self.ctrl_hi[acts])
        self._last_applied[side] = stamp
        self.input_age.append(time.time() - stamp * 1e-9)
        self.applied_stamp_ns = max(self.applied_stamp_ns or 0, stamp)

    def apply_inputs(self) -> None:
        """Each control tick: who is followed (logging changes), followed forearms toward their wrists
        (rate-limited), and any joint state not applied yet; held hands keep their targets."""
        now = self.now()
        if self.calibration is None:
            self._try_calibrate()
        for s in SIDES:
            follow, change = self.gates[s].update(now, self.calibration is not None)
            self.following[s] = follow
            if change is not None:
                if change.startswith("lost") and self.calibration is not None:
                    self.holds[s] += 1
                    self.get_logger().warning(f"{s} hand {change}: holding it where it is")
                elif change == "following":
                    self.get_logger().info(f"{s} hand tracked: following it")
            if not follow:
                continue
            wrist, w_stamp = self.wrist[s]
            target = forearm_target(
                wrist, s, self.calibration, self.rest[s], float(self.p["scale"]), self.slides
            )
            max_step = float(self.p["max_forearm_speed"]) * self.dt
            self.forearm_cmd[s] = rate_limit(self.forearm_cmd[s], target, max_step)
            self.data.ctrl[self.idx.hand_actuators[s][:3]] = self.forearm_cmd[s]
            self.applied_stamp_ns = max(self.applied_stamp_ns or 0, w_stamp)
            self._apply_joints(s)

    def stamp(self):
        """Output stamp: the newest applied capture stamp, or ROS time before any input."""
        if self.applied_stamp_ns is None:
            return self.get_clock().now().to_msg()
        from builtin_interfaces.msg import Time

        sec, nsec = divmod(self.applied_stamp_ns, 1_000_000_000)
        return Time(sec=int(sec), nanosec=int(nsec))

    def step_physics(self, active: np.ndarray) -> tuple[np.ndarray, list[tuple[int, bool]]]:
        """``n_sub`` physics steps; returns the new activations and the (key, pressed) edges."""
        from apr_sim.world.scene import key_activations

        events: list[tuple[int, bool]] = []
        for _ in range(self.n_sub):
            self._mj.mj_step(self.model, self.data)
            now_active = key_activations(self.model, self.data, self.idx)
            on, off = key_edges(active, now_active)
            events += [(int(k), False) for k in off] + [(int(k), True) for k in on]
            active = now_active
        return active, events

    def publish_notes(self, events: list[tuple[int, bool]], velocity: int) -> None:
        """One piano/notes message for this step's key events."""
        msg = JointState()
        msg.header.stamp = self.stamp()
        msg.name = [KEY_NAMES[k] for k, _ in events]
        msg.position = [float(midi_pitch(k)) for k, _ in events]
        msg.velocity = [float(velocity if on else 0) for _, on in events]
        msg.effort = [1.0 if on else 0.0 for _, on in events]
        self.notes_pub.publish(msg)

    def publish_view(self) -> None:
        """mirror/view: the view model and, once calibrated, where the sim lies in the tracking frame."""
        msg = String()
        msg.data = view_message(self.model, self.calibration, self.rest_wrists, float(self.p["scale"]))
        self.view_pub.publish(msg)

    def publish_state(self, active: np.ndarray) -> None:
        """piano/keys, piano/sustain and both sim hands' joint states."""
        from apr_sim.world.scene import sustain_activation, sustain_state

        stamp, d, idx = self.stamp(), self.data, self.idx
        act = active.astype(float)
        self.keys_pub.publish(joint_state(stamp, KEY_NAMES, d.qpos[idx.key_qpos], d.qvel[idx.key_dof], act))
        pedal = sustain_state(self.model, d, idx)
        on = float(sustain_activation(self.model, d, idx))
        self.sustain_pub.publish(joint_state(stamp, [SUSTAIN_NAME], [pedal], (), [on]))
        for s in SIDES:
            q, qd = d.qpos[idx.arm_qpos[s]], d.qvel[idx.arm_dof[s]]
            self.hand_pubs[s].publish(joint_state(stamp, self.arm_names[s], q, qd))


def main(argv: list[str] | None = None) -> int:
    """Entry point (``hand_mirror`` / ``python -m apr_sim.serve.hand_mirror``)."""
    overrides, ros_argv = parse_node_args("hand_mirror", __doc__.split("\n")[0], PARAMS, argv)
    rclpy.init(args=ros_argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    node = None
    try:
        try:
            node = HandMirror(overrides)
        except ValueError as exc:
            print(f"hand_mirror: error: {exc}", file=sys.stderr, flush=True)
            return 2
        if node.p["viewer"]:
            from apr_sim.media.viewer import display_problem

            problem = display_problem()
            if problem is not None:
                print(
                    f"hand_mirror: error: {problem.split(': run piano_sim')[0]}: run it in a desktop session "
                    "(or `xvfb-run -a hand_mirror --viewer` to try it without a screen), or leave --viewer "
                    "out and watch sim/hands/*/joint_states and piano/keys in Foxglove (docs/graph.md)",
                    file=sys.stderr,
                    flush=True,
                )
                return 2
        run(node, stop)
        return 0
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
