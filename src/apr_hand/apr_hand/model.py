"""Shadow Hand models on 3-DoF forearms, built with MjSpec (shared by the sim, IK and features)."""

from __future__ import annotations

import re
from functools import lru_cache
from typing import Final

import mujoco
import numpy as np

from apr_hand.assets import shadow_hand_xml
from apr_hand.spec import (
    FINGERTIP_BODIES,
    FINGERTIP_SITES,
    FOREARM_ACTUATORS,
    FOREARM_JOINTS,
    HAND_JOINTS,
    PREFIX,
    SIDES,
    WRIST_SITE,
    Side,
)

# RoboPianist's hand placement (world frame): keyboard along world y, player on +x side.
HAND_MOUNT_POS: Final[dict[str, tuple[float, float, float]]] = {
    "left": (0.4, -0.15, 0.13),
    "right": (0.4, 0.15, 0.13),
}
HAND_MOUNT_QUAT: Final[tuple[float, float, float, float]] = (-0.5, -0.5, 0.5, 0.5)
# Forearm slide ranges relative to the mount (m): x depth, y along the keyboard, z height. These are the
# hands-only model's (FK and the APR features do not depend on them) and this project's earlier world's;
# the piano world sets PianoMime's per side (``apr_sim.world.forearm``, which knows the piano's span).
FOREARM_RANGE: Final[dict[str, tuple[float, float]]] = {
    "forearm_tx": (-0.2, 0.1),
    "forearm_ty": (-0.65, 0.65),
    "forearm_tz": (-0.1, 0.1),
}
FOREARM_KP: Final[float] = 300.0
FOREARM_FORCE: Final[float] = 60.0
# Gravity compensation of the arm and hand bodies (a robot arm holds its own weight): without it the
# 3.8 kg hand sags 0.12 m below its forearm_tz target (m·g / FOREARM_KP) onto the keys.
HAND_GRAVCOMP: Final[float] = 1.0
# Fingertip sites on the distal bodies, at the pad tip (body frame, metres).
FINGERTIP_SITE_POS: Final[dict[str, tuple[float, float, float]]] = {
    "thdistal": (0.0, -0.004, 0.024),
    "ffdistal": (0.0, -0.004, 0.024),
    "mfdistal": (0.0, -0.004, 0.024),
    "rfdistal": (0.0, -0.004, 0.024),
    "lfdistal": (0.0, -0.004, 0.024),
}


# Optional capsule colliders replacing the distal collision meshes: (radius, z_from, z_to) along the
# distal body's z axis, fitted to the mesh bounds (finger: |x| ≤ 8.6 mm, z 4.7–32 mm; thumb: |x| ≤ 10.6
# mm, z 3.3–35 mm). About half the key contacts of the meshes and cheaper collision checks.
FINGERTIP_CAPSULES: Final[dict[str, tuple[float, float, float]]] = {
    "thdistal": (0.009, 0.0123, 0.026),
    "ffdistal": (0.0075, 0.012, 0.0245),
    "mfdistal": (0.0075, 0.012, 0.0245),
    "rfdistal": (0.0075, 0.012, 0.0245),
    "lfdistal": (0.0075, 0.012, 0.0245),
}


def add_hand(parent_spec: mujoco.MjSpec, side: Side, fingertip_capsules: bool = False) -> None:
    """Attach one Shadow Hand on a 3-slide forearm mount to ``parent_spec``'s world body.

    Adds bodies ``{p}forearm_mount`` (the slides) → ``{p}forearm`` (the MJCF root), fingertip sites
    ``{p}thumb_tip`` … ``{p}little_tip``, ``{p}wrist_site``, and 3 forearm position actuators that
    come first among this hand's actuators. ``fingertip_capsules`` swaps the five distal collision
    meshes for ``FINGERTIP_CAPSULES`` (visual meshes unchanged).
    """
    p = PREFIX[side]
    hand = _load_unprefixed_hand_spec(side)  # the attach below prefixes every name with p
    if fingertip_capsules:
        _use_fingertip_capsules(hand)
    for body_name, site_name in zip(FINGERTIP_BODIES, FINGERTIP_SITES, strict=True):
        body = hand.body(body_name)
        body.add_site(name=site_name, pos=FINGERTIP_SITE_POS[body_name], size=[0.004, 0, 0], group=4)
    hand.body("wrist").add_site(name=WRIST_SITE, size=[0.004, 0, 0], group=4)

    # Actuators are listed in attach order: forearm actuators must exist before the hand's.
    for body in hand.bodies:
        if body.name:  # skip the MJCF's world body
            body.gravcomp = HAND_GRAVCOMP
    mount = parent_spec.worldbody.add_body(
        name=p + "forearm_mount", pos=HAND_MOUNT_POS[side], gravcomp=HAND_GRAVCOMP
    )
    for axis, joint in zip(np.eye(3), FOREARM_JOINTS, strict=True):
        mount.add_joint(
            name=p + joint,
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=axis,
            range=FOREARM_RANGE[joint],
            damping=20.0,
            armature=0.1,
        )
    for joint, act in zip(FOREARM_JOINTS, FOREARM_ACTUATORS, strict=True):
        parent_spec.add_actuator(
            name=p + act,
            target=p + joint,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            ctrlrange=FOREARM_RANGE[joint],
            ctrllimited=True,
            forcerange=(-FOREARM_FORCE, FOREARM_FORCE),
            forcelimited=True,
            gaintype=mujoco.mjtGain.mjGAIN_FIXED,
            gainprm=[FOREARM_KP] + [0] * 9,
            biastype=mujoco.mjtBias.mjBIAS_AFFINE,
            biasprm=[0, -FOREARM_KP, 0] + [0] * 7,
        )
    # impratio from the hand MJCF (better finger contact friction) must survive the attach.
    parent_spec.option.impratio = max(parent_spec.option.impratio, hand.option.impratio)
    frame = mount.add_frame(quat=HAND_MOUNT_QUAT)
    root = hand.body("forearm")
    root.quat = [1, 0, 0, 0]  # the mount frame carries the orientation
    frame.attach_body(root, p, "")


def _use_fingertip_capsules(hand: mujoco.MjSpec) -> None:
    for body_name, (radius, z0, z1) in FINGERTIP_CAPSULES.items():
        for geom in hand.body(body_name).geoms:
            if geom.contype or geom.conaffinity:  # the collision mesh, not the visual one
                geom.type = mujoco.mjtGeom.mjGEOM_CAPSULE
                geom.meshname = ""
                geom.fromto = [0, 0, z0, 0, 0, z1]
                geom.size = [radius, 0, 0]


def _load_unprefixed_hand_spec(side: Side) -> mujoco.MjSpec:
    """The Shadow Hand MJCF of one side with its own side prefix taken off every name and by-name
    reference (``name``, ``joint``, ``tendon``, ``body1``, ``body2``: the only attributes that carry
    it), so that attaching it with that prefix gives the MJCF's names back (and prefixes the meshes
    and materials, which both MJCFs name alike). Done on the text because renaming a spec's joints
    leaves its tendons' wraps pointing at the old names (the tendons then vanish at compile)."""
    xml, p = shadow_hand_xml(side), PREFIX[side]
    text = re.sub(rf'\b(name|joint|tendon|body1|body2)="{p}', r'\1="', xml.read_text())
    if f'"{p}' in text:  # a newer MJCF with another attribute that names an element
        raise ValueError(f"{xml} has {p!r} names in attributes _load_unprefixed_hand_spec does not know")
    spec = mujoco.MjSpec.from_string(text)
    spec.compiler.degree = False
    spec.meshdir = str(xml.parent / spec.meshdir)
    return spec


def build_hands_spec(sides: tuple[Side, ...] = SIDES) -> mujoco.MjSpec:
    """A hands-only world (no piano): for IK, forward kinematics and the APR features."""
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    spec.option.timestep = 0.005
    for side in sides:
        add_hand(spec, side)
    disable_hand_hand_collisions(spec)
    return spec


def disable_hand_hand_collisions(spec: mujoco.MjSpec) -> None:
    """Left and right hands never collide with each other (their forearms would jam).

    Excludes every (left body, right body) pair; collisions within a hand and with the piano stay.
    """
    left = [b.name for b in spec.bodies if b.name.startswith(PREFIX["left"])]
    right = [b.name for b in spec.bodies if b.name.startswith(PREFIX["right"])]
    for bl in left:
        for br in right:
            spec.add_exclude(bodyname1=bl, bodyname2=br)


@lru_cache(maxsize=4)
def hands_model(sides: tuple[Side, ...] = SIDES) -> mujoco.MjModel:
    """Compiled hands-only model (cached; treat as read-only)."""
    return build_hands_spec(sides).compile()


def arm_qpos_addresses(model: mujoco.MjModel, side: Side) -> np.ndarray:
    """qpos indices of one hand's 27 arm joints (forearm slides + hand), in ARM_JOINTS order."""
    names = [PREFIX[side] + j for j in FOREARM_JOINTS + HAND_JOINTS]
    return np.array([model.jnt_qposadr[model.joint(n).id] for n in names], dtype=np.int64)
