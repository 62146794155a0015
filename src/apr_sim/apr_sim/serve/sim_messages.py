"""What piano_sim publishes, as pure functions of the env's state: sim-time stamps, JointState and
goal messages, and ``read_sim_state`` (arm, key and pedal state in the documented orders).

Topic names are relative (under the node's namespace); see ``apr_sim.serve.piano_sim`` for the
topics and their contents.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from apr_hand.qos import RELIABLE_QOS
from apr_hand.spec import SIDES
from builtin_interfaces.msg import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Float32MultiArray, MultiArrayDimension

from apr_hand import topics
from apr_sim.world.piano_geometry import NUM_KEYS

# The sim's hands have their own names: hand_retargeter owns hands/{side}/joint_states.
KEYS_TOPIC: Final[str] = topics.KEYS
SUSTAIN_TOPIC: Final[str] = topics.SUSTAIN
GOAL_TOPIC: Final[str] = topics.GOAL
CLOCK_TOPIC: Final[str] = topics.CLOCK
KEY_NAMES: Final[list[str]] = [f"key_{k:02d}" for k in range(NUM_KEYS)]
SUSTAIN_NAME: Final[str] = "sustain_pedal"
STATE_QOS: Final = RELIABLE_QOS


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
        from apr_sim.world.scene import scene_index, sustain_state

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
