"""What one control step scores from the physics state it ends in: the one composition of the
task's pieces that ``PianoEnv.step`` (one env, numpy) and ``WarpPianoEnv.step_tensors`` (N worlds,
torch) both call, so the two differ only in the physics, the IK solve and where arrays live.

From the joint positions and the step's goal row it derives the key states and activations
(``piano_state``), the pedal's state, and r^G's three terms and their sum (``reward``; the forearm
test is the engine's, ``Physics.forearms_collide``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from apr_sim.env.piano_state import key_states, sustain_state
from apr_sim.env.reward import forearm_reward, key_press_reward, sustain_reward
from apr_sim.world.piano_geometry import SUSTAIN_ACTIVATION_THRESHOLD


@dataclass(frozen=True)
class PianoJoints:
    """Where the piano's joints are in qpos and when a key counts as pressed, in the backend's
    array type: ``key_qpos`` a slice or an index array (88,), ``sustain_qpos`` an int,
    ``key_max_angles`` / ``key_on_angle`` (88,) (``SceneLayout``'s)."""

    key_qpos: Any
    sustain_qpos: int
    key_max_angles: Any
    key_on_angle: Any


@dataclass(frozen=True)
class StepScore:
    """A step's task quantities: for one env scalars and (88,) arrays, for a batch (N, …)."""

    key_state: Any
    """Key depressions in [0, 1] (the observation's s_piano)."""
    key_active: Any
    """Keys past their activation angle (bool)."""
    sustain: Any
    """The pedal's depression in [0, 1]."""
    goal_keys: Any
    """The goal row's keys to hold (bool)."""
    goal_sustain: Any
    """The goal row's pedal value."""
    terms: dict[str, Any]
    """r^G's terms: ``key``, ``sustain``, ``forearm``."""
    reward: Any
    """r^G = r_key + r_sustain + r_forearm."""


def read_piano(qpos: Any, joints: PianoJoints) -> tuple[Any, Any, Any]:
    """(key depressions, key activations, the pedal's depression) from ``qpos`` (…, nq) float64."""
    key_state, key_active = key_states(qpos[..., joints.key_qpos], joints.key_max_angles, joints.key_on_angle)
    return key_state, key_active, sustain_state(qpos[..., joints.sustain_qpos])


def tip_heights(sites: Any) -> Any:
    """z_tip − z_wrist (…, 2, 5), Φ's heights, from each hand's wrist, thumb..little sites
    (…, 2, 6, 3): the forearm slides only translate the hand, so these equal the features' FK of
    the hand joints (to 1e-12 m) at no extra cost."""
    return sites[..., 1:, 2] - sites[..., :1, 2]


def score_step(
    qpos: Any, goal_keys: Any, goal_sustain: Any, goal_key_divisor: Any, forearms_collide: Any,
    joints: PianoJoints,
) -> StepScore:  # fmt: skip
    """The task's reading of a state: ``qpos`` (…, nq) float64; the goal of the step just
    simulated as ``SongTables``' rows: ``goal_keys`` (…, 88) bool, ``goal_sustain`` the pedal
    (the goal roll's last column), ``goal_key_divisor`` the number of goal keys, 1 where none;
    ``forearms_collide`` a bool or (N,) bools."""
    key_state, key_active, sustain = read_piano(qpos, joints)
    terms = {
        "key": key_press_reward(goal_keys, key_state, key_active, goal_key_divisor),
        "sustain": sustain_reward(goal_sustain, sustain >= SUSTAIN_ACTIVATION_THRESHOLD),
        "forearm": forearm_reward(forearms_collide),
    }
    reward = terms["key"] + terms["sustain"] + terms["forearm"]
    return StepScore(key_state, key_active, sustain, goal_keys, goal_sustain, terms, reward)
