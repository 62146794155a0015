"""The environment's physics model: ``scene.build_scene_spec()`` plus the ``PhysicsConfig`` choices.

Defaults follow PianoMime, whose setup the paper adopts (facts with source paths in
``shared/notes/pianomime-robopianist-facts.md``, §4 and §6):

* the Shadow Hand MJCF as shipped: its four ``*J0`` tendon actuators drive q_J1 + q_J2 of the long
  fingers and nothing ties J1 to J2 (PianoMime and RoboPianist add no ``<equality>``);
* gravity compensation on every hand body (PianoMime ``single_task/utils.py`` hard-codes it;
  RoboPianist's default is off);
* PianoMime's forearm slides (``apr_sim.world.forearm``: depth ±0.1 m, the whole keyboard, height
  −0.04 … 0 m) with position servos of kp = 3·stiffness and damping critical for the un-tripled
  stiffness, no force limit (PianoMime ``robopianist/models/hands/shadow_hand.py``: stiffness 300
  along the keyboard and toward the player, 1000 vertically).

Opt-in options for ablations, each off by default: ``distal_coupling`` (a soft J1 = J2 joint
equality, as this project shipped before; it makes DIP = PIP by construction),
``forearm_slides="wide"`` (this project's slide ranges and stiffness before issue 19) and
explicit forearm gains (``forearm_kp`` / ``forearm_damping`` / ``forearm_force``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Final

import mujoco
from apr_hand.model import hands_model
from apr_hand.spec import FOREARM_ACTUATORS, FOREARM_JOINTS, PREFIX, SIDES

from apr_sim.world.forearm import (
    DEFAULT_FOREARM_SLIDES,
    check_forearm_slides,
    set_slide_ranges,
    slide_stiffness,
)
from apr_sim.world.scene import build_scene_spec

COUPLED_FINGERS: Final[tuple[str, ...]] = ("FF", "MF", "RF", "LF")
PIANOMIME_KP_FACTOR: Final[float] = 3.0


@dataclass(frozen=True)
class PhysicsConfig:
    """Physics choices of the env model (hashable: one compiled model per distinct config)."""

    distal_coupling: bool = False
    """Opt-in soft equality q_J1 = q_J2 on FF/MF/RF/LF (not in the MJCF, PianoMime or the paper)."""
    gravity_compensation: bool = True
    """gravcomp = 1 on the forearm mounts and hand bodies (PianoMime: on; RoboPianist: off)."""
    forearm_slides: str = DEFAULT_FOREARM_SLIDES
    """Forearm slide ranges and stiffness (``apr_sim.world.forearm.FOREARM_SLIDES``): "pianomime"
    or this project's "wide" ones."""
    forearm_kp: tuple[float, float, float] | None = None
    """Forearm servo gains (N/m, tx ty tz); None: 3 × the slides' stiffness (PianoMime's kp)."""
    forearm_damping: tuple[float, float, float] | None = None
    """Forearm slide damping (N·s/m); None: critical for the un-tripled stiffness and the moved mass."""
    forearm_force: float | None = None
    """Forearm force limit (N); None: unlimited, as PianoMime."""

    def __post_init__(self) -> None:
        check_forearm_slides(self.forearm_slides)


def add_distal_coupling(spec: mujoco.MjSpec) -> None:
    """Soft equality q_J1 = q_J2 on FF/MF/RF/LF of both hands (ablation option only)."""
    for side in SIDES:
        for finger in COUPLED_FINGERS:
            spec.add_equality(
                name=f"{PREFIX[side]}{finger}_J1_J2",
                type=mujoco.mjtEq.mjEQ_JOINT,
                objtype=mujoco.mjtObj.mjOBJ_JOINT,
                name1=f"{PREFIX[side]}{finger}J1",
                name2=f"{PREFIX[side]}{finger}J2",
                data=[0, 1, 0, 0, 0] + [0] * 7,  # q1 = 0 + 1·q2
            )


def critical_damping(stiffness: float, mass: float) -> float:
    """c = 2·√(k·m): the damping of a critically damped mass-spring."""
    return 2.0 * math.sqrt(stiffness * mass)


def set_forearm_servos(spec: mujoco.MjSpec, config: PhysicsConfig, moved_mass: float) -> None:
    """Forearm slide gains, damping and force limit from ``config`` (PianoMime's where None)."""
    stiffness = slide_stiffness(config.forearm_slides)
    kp = config.forearm_kp or tuple(PIANOMIME_KP_FACTOR * k for k in stiffness)
    damping = config.forearm_damping or tuple(critical_damping(k, moved_mass) for k in stiffness)
    for side in SIDES:
        for joint, c in zip(FOREARM_JOINTS, damping, strict=True):
            spec.joint(PREFIX[side] + joint).damping = [c, 0.0, 0.0]
        for act, k in zip(FOREARM_ACTUATORS, kp, strict=True):
            a = spec.actuator(PREFIX[side] + act)
            a.gainprm = [k] + [0] * 9
            a.biasprm = [0, -k, 0] + [0] * 7
            if config.forearm_force is None:
                a.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
            else:
                a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
                a.forcerange = [-config.forearm_force, config.forearm_force]


def _hand_mass() -> float:
    """Mass (kg) one forearm slide moves: the mount's subtree (forearm + hand)."""
    model = hands_model()
    return float(model.body_subtreemass[model.body(PREFIX["right"] + "forearm_mount").id])


def build_env_spec(config: PhysicsConfig = PhysicsConfig()) -> mujoco.MjSpec:
    """The scene spec with ``config``'s physics choices applied."""
    spec = build_scene_spec()
    if not config.gravity_compensation:
        for body in spec.bodies:
            if body.name.startswith(tuple(PREFIX.values())):
                body.gravcomp = 0.0
    if config.distal_coupling:
        add_distal_coupling(spec)
    set_slide_ranges(spec, config.forearm_slides)
    set_forearm_servos(spec, config, _hand_mass())
    return spec


@lru_cache(maxsize=4)
def env_model(config: PhysicsConfig = PhysicsConfig()) -> mujoco.MjModel:
    """Compiled environment model for ``config`` (cached per process; treat as read-only)."""
    return build_env_spec(config).compile()
