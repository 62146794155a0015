"""The environment's physics model: ``scene.build_scene_spec()`` plus two tuning changes for control.

1. J1 = J2 coupling on the four tendon fingers (a soft joint equality). The MJCF drives only the sum
   J1 + J2 (tendon actuator ``*J0``) and leaves the split to gravity and contacts: the same
   actuator target then gives fingertip positions centimetres apart. The real Shadow Hand's coupled
   distal joints move together; the IK prior assumes exactly that.
2. Stiffer, well-damped forearm servos. The forearm + hand weighs ~3.8 kg; with kp = 300 N/m and
   20 N·s/m (``hand_model``'s defaults) the slides settle in ~0.4 s, too slow to follow a melody at
   20 Hz. ``FOREARM_KP`` gives ω ≈ 23 rad/s with damping ratio ≈ 0.7.

Both are measured to matter for the IK prior's open-loop F1 (see ``apr_sim.ik_prior_eval``).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Final

import mujoco

from apr_sim.hand_spec import FOREARM_ACTUATORS, FOREARM_JOINTS, PREFIX, SIDES
from apr_sim.scene import build_scene_spec

COUPLED_FINGERS: Final[tuple[str, ...]] = ("FF", "MF", "RF", "LF")
FOREARM_KP: Final[float] = 2000.0  # N/m
FOREARM_DAMPING: Final[float] = 120.0  # N·s/m
FOREARM_FORCE: Final[float] = 300.0  # N


def add_distal_coupling(spec: mujoco.MjSpec) -> None:
    """Soft equality q_J1 = q_J2 on FF/MF/RF/LF of both hands."""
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


def stiffen_forearms(spec: mujoco.MjSpec) -> None:
    """Forearm slide servos with FOREARM_KP / FOREARM_DAMPING / FOREARM_FORCE."""
    for side in SIDES:
        for joint in FOREARM_JOINTS:
            spec.joint(PREFIX[side] + joint).damping = [FOREARM_DAMPING, 0.0, 0.0]
        for act in FOREARM_ACTUATORS:
            a = spec.actuator(PREFIX[side] + act)
            a.gainprm = [FOREARM_KP] + [0] * 9
            a.biasprm = [0, -FOREARM_KP, 0] + [0] * 7
            a.forcerange = [-FOREARM_FORCE, FOREARM_FORCE]


def build_env_spec() -> mujoco.MjSpec:
    """The scene spec with the environment's coupling and forearm servos."""
    spec = build_scene_spec()
    add_distal_coupling(spec)
    stiffen_forearms(spec)
    return spec


@lru_cache(maxsize=1)
def env_model() -> mujoco.MjModel:
    """Compiled environment model (cached per process; treat as read-only)."""
    return build_env_spec().compile()
