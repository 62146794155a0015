"""The MuJoCo world: an 88-key hinged piano, a sustain pedal and two Shadow Hands, built with MjSpec.

Layout (world frame = RoboPianist's, see ``piano_geometry``): keyboard along y, player at +x, hands
mounted by ``apr_hand.model.add_hand``.

Model order (fixed, checked by tests):
  * qpos/dof: 88 key hinges (key 0..87), the sustain slide, then the left hand's 27 arm joints
    (``ARM_JOINTS``), then the right hand's 27 → nq = nv = 143;
  * actuators = the 47-d action: ``[left ACTUATORS (23), right ACTUATORS (23), sustain]``. Action 47
    (index 46, ``SUSTAIN_ACTION_INDEX``) is the pedal's command in [0, 1] (1 = fully down); its
    position servo moves the pedal within one control step. The pedal *state* observed is its
    normalised slide position (``sustain_state``), on at ≥ 0.5 (``sustain_activation``).

Keys are spring-loaded hinges at their back edge, resting on their lower limit (preloaded spring)
with a hard limit at full travel. Keys collide with the hands but not with each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Final

import mujoco
import numpy as np
from apr_hand.constants import CONTROL_DT
from apr_hand.model import add_hand, disable_hand_hand_collisions
from apr_hand.spec import (
    ACTUATORS,
    ARM_JOINTS,
    FINGERTIP_SITES,
    NUM_ACTUATORS_PER_HAND,
    SIDES,
    SUSTAIN_ACTION_INDEX,
    WRIST_SITE,
    Side,
    prefixed,
)

from apr_sim.world import piano_geometry as pg

TIMESTEP: Final[float] = 0.005
N_SUBSTEPS: Final[int] = round(CONTROL_DT / TIMESTEP)  # 10

# Key springs: a preload (spring rest angle below the lower limit) keeps a key up against gravity;
# black keys are lighter and get a softer spring so both need ~1–1.5 N at the press point.
KEY_STIFFNESS: Final[dict[bool, float]] = {False: 2.0, True: 1.0}  # N·m/rad, keyed by is_black
KEY_SPRINGREF: Final[float] = np.deg2rad(-1.0)
KEY_DAMPING: Final[float] = 0.05  # ≈ critical for a white key
KEY_ARMATURE: Final[float] = 1e-4
# A stiff travel stop: MuJoCo's default limit lets a 1 N·m push sink ~6° past full travel; this ~0.3°.
KEY_LIMIT_SOLREF: Final[tuple[float, float]] = (0.01, 1.0)
KEY_LIMIT_SOLIMP: Final[tuple[float, ...]] = (0.95, 0.99, 0.001, 0.5, 2.0)

SUSTAIN_TRAVEL: Final[float] = 0.02  # m, visual pedal stroke
SUSTAIN_MASS: Final[float] = 0.1
SUSTAIN_KP: Final[float] = 1000.0  # ω ≈ 100 rad/s: settles well within one 50 ms control step
SUSTAIN_DAMPING: Final[float] = 20.0  # ≈ critical
SUSTAIN_POS: Final[tuple[float, float, float]] = (0.05, -pg.PIANO_LENGTH / 2 - 0.06, 0.03)

KEY_RGBA: Final[dict[bool, tuple[float, float, float, float]]] = {
    False: (0.95, 0.95, 0.93, 1.0),
    True: (0.06, 0.06, 0.06, 1.0),
}


def key_joint_name(key: int) -> str:
    """Name of a key's hinge joint (also its body and geom stem)."""
    return f"key_{key:02d}"


SUSTAIN_JOINT: Final[str] = "sustain_pedal"
SUSTAIN_ACTUATOR: Final[str] = "A_sustain"


def build_scene_spec(
    *,
    shadows: bool = False,
    floor: bool = True,
    offscreen_size: tuple[int, int] = (1280, 720),
    fingertip_capsules: bool = False,
) -> mujoco.MjSpec:
    """The full scene as an (uncompiled) MjSpec: piano, sustain pedal, both hands.

    ``shadows`` turns on light shadows (slow offscreen on CPU); ``floor`` adds a visual-only floor;
    ``fingertip_capsules`` uses capsule colliders for the distal phalanges (see ``apr_hand.model``).
    Raises ``apr_hand.assets.AssetsNotFoundError`` when the Shadow Hand MJCF is missing.
    """
    spec = mujoco.MjSpec()
    spec.modelname = "apr_piano"
    spec.compiler.degree = False
    spec.option.timestep = TIMESTEP
    spec.visual.global_.offwidth, spec.visual.global_.offheight = offscreen_size
    spec.visual.quality.shadowsize = 2048 if shadows else 0
    _add_lights_and_cameras(spec, shadows, floor)
    _add_piano(spec)
    _add_sustain_pedal(spec)
    for side in SIDES:
        add_hand(spec, side, fingertip_capsules=fingertip_capsules)
    disable_hand_hand_collisions(spec)
    _add_sustain_actuator(spec)  # last: action index 46
    return spec


def _add_lights_and_cameras(spec: mujoco.MjSpec, shadows: bool, floor: bool) -> None:
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.4, 0.4, 0.4]
    wb = spec.worldbody
    wb.add_light(name="key_light", pos=[0.6, 0.0, 1.5], dir=[-0.35, 0.0, -1.0], castshadow=shadows)
    wb.add_light(name="fill_light", pos=[0.3, -0.8, 1.0], dir=[0.0, 0.6, -1.0], castshadow=False)
    if floor:
        wb.add_geom(
            name="floor",
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[2.0, 2.0, 0.05],
            rgba=[0.35, 0.33, 0.32, 1.0],
            contype=0,
            conaffinity=0,
        )
    # Player's view from behind and above the hands, and a top-down view.
    wb.add_camera(name="player", pos=[0.85, 0.0, 0.65], xyaxes=[0, 1, 0, -0.6, 0, 0.8], fovy=60)
    wb.add_camera(name="top", pos=[0.1, 0.0, 1.3], xyaxes=[0, 1, 0, -1, 0, 0], fovy=55)


def _add_piano(spec: mujoco.MjSpec) -> None:
    piano = spec.worldbody.add_body(name="piano")
    piano.add_geom(
        name="piano_base",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=pg.BASE_POS,
        size=[pg.BASE_LENGTH / 2, pg.PIANO_LENGTH / 2, pg.BASE_HEIGHT / 2],
        rgba=[0.12, 0.1, 0.09, 1.0],
        contype=0,
        conaffinity=1,  # hands may bump into it
    )
    for k in range(pg.NUM_KEYS):
        black = bool(pg.BLACK_MASK[k])
        x, y, z_top = pg.key_center(k)
        length, width, height = pg.KEY_LENGTHS[k], pg.KEY_WIDTHS[k], pg.KEY_HEIGHTS[k]
        name = key_joint_name(k)
        # Body frame on the hinge line (back edge, mid-height), so the geom sits at +length/2.
        body = piano.add_body(name=name, pos=[pg.HINGE_X, y, z_top - height / 2])
        body.add_joint(
            name=name,
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 1, 0],  # +angle lowers the front (+x) edge
            range=[0.0, float(pg.KEY_MAX_ANGLES[k])],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            stiffness=KEY_STIFFNESS[black],
            springref=KEY_SPRINGREF,
            damping=KEY_DAMPING,
            armature=KEY_ARMATURE,
            solref_limit=KEY_LIMIT_SOLREF,
            solimp_limit=KEY_LIMIT_SOLIMP,
        )
        body.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[length / 2, 0, 0],
            size=[length / 2, width / 2, height / 2],
            mass=float(pg.KEY_MASSES[k]),
            rgba=KEY_RGBA[black],
            contype=0,  # keys never touch each other …
            conaffinity=1,  # … but hand geoms (contype 1) touch keys
        )
        assert abs(x - (pg.HINGE_X + length / 2)) < 1e-12  # geometry and body agree


def _add_sustain_pedal(spec: mujoco.MjSpec) -> None:
    pedal = spec.worldbody.add_body(name="sustain_pedal", pos=SUSTAIN_POS, gravcomp=1.0)
    pedal.add_joint(
        name=SUSTAIN_JOINT,
        type=mujoco.mjtJoint.mjJNT_SLIDE,
        axis=[0, 0, -1],  # +q = pressed down
        range=[0.0, SUSTAIN_TRAVEL],
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        damping=SUSTAIN_DAMPING,
    )
    pedal.add_geom(
        name="sustain_pedal",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.04, 0.015, 0.005],
        mass=SUSTAIN_MASS,
        rgba=[0.8, 0.65, 0.2, 1.0],
        contype=0,
        conaffinity=0,
    )


def _add_sustain_actuator(spec: mujoco.MjSpec) -> None:
    # ctrl in [0, 1] → slide target ctrl·travel: force = kp·(travel·ctrl − q).
    spec.add_actuator(
        name=SUSTAIN_ACTUATOR,
        target=SUSTAIN_JOINT,
        trntype=mujoco.mjtTrn.mjTRN_JOINT,
        ctrlrange=[0.0, 1.0],
        ctrllimited=True,
        gaintype=mujoco.mjtGain.mjGAIN_FIXED,
        gainprm=[SUSTAIN_KP * SUSTAIN_TRAVEL] + [0] * 9,
        biastype=mujoco.mjtBias.mjBIAS_AFFINE,
        biasprm=[0, -SUSTAIN_KP, 0] + [0] * 7,
    )


@lru_cache(maxsize=2)
def scene_model(shadows: bool = False) -> mujoco.MjModel:
    """Compiled default scene (cached per process; copy it with ``copy.deepcopy`` to modify)."""
    return build_scene_spec(shadows=shadows).compile()


@dataclass(frozen=True)
class SceneIndex:
    """Addresses into a compiled scene model (all numpy int arrays unless noted).

    Attributes:
        key_joint_ids: (88,) joint id of each key's hinge.
        key_geom_ids: (88,) geom id of each key's box (e.g. to tint goal keys).
        key_qpos: (88,) qpos address of each key hinge.
        key_dof: (88,) dof address of each key hinge.
        key_max_angles: (88,) float, hinge angle at full travel.
        sustain_joint_id, sustain_qpos, sustain_dof, sustain_actuator: ints for the pedal.
        arm_qpos: {side: (27,)} qpos addresses in ``ARM_JOINTS`` order (forearm slides + hand).
        arm_dof: {side: (27,)} dof addresses, same order.
        hand_actuators: {side: (23,)} actuator ids in ``ACTUATORS`` order.
        actuator_ids: (47,) actuator id of each action component (left 23, right 23, sustain).
        fingertip_sites: (2, 5) site ids, [left, right] × thumb..little.
        wrist_sites: (2,) site ids [left, right].
    """

    key_joint_ids: np.ndarray
    key_geom_ids: np.ndarray
    key_qpos: np.ndarray
    key_dof: np.ndarray
    key_max_angles: np.ndarray
    sustain_joint_id: int
    sustain_qpos: int
    sustain_dof: int
    sustain_actuator: int
    arm_qpos: dict[Side, np.ndarray]
    arm_dof: dict[Side, np.ndarray]
    hand_actuators: dict[Side, np.ndarray]
    actuator_ids: np.ndarray
    fingertip_sites: np.ndarray
    wrist_sites: np.ndarray

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> SceneIndex:
        """Look every address up by name (raises ``KeyError`` on a model that is not a scene)."""
        kj = np.array([model.joint(key_joint_name(k)).id for k in range(pg.NUM_KEYS)])
        sj = model.joint(SUSTAIN_JOINT).id
        arm_j = {s: np.array([model.joint(n).id for n in prefixed(s, ARM_JOINTS)]) for s in SIDES}
        hand_act = {s: np.array([model.actuator(n).id for n in prefixed(s, ACTUATORS)]) for s in SIDES}
        sustain_act = model.actuator(SUSTAIN_ACTUATOR).id
        act = np.concatenate([hand_act["left"], hand_act["right"], [sustain_act]])
        assert act.shape == (2 * NUM_ACTUATORS_PER_HAND + 1,) and SUSTAIN_ACTION_INDEX == act.size - 1
        return cls(
            key_joint_ids=kj,
            key_geom_ids=np.array([model.geom(key_joint_name(k)).id for k in range(pg.NUM_KEYS)]),
            key_qpos=model.jnt_qposadr[kj].copy(),
            key_dof=model.jnt_dofadr[kj].copy(),
            key_max_angles=model.jnt_range[kj, 1].copy(),
            sustain_joint_id=int(sj),
            sustain_qpos=int(model.jnt_qposadr[sj]),
            sustain_dof=int(model.jnt_dofadr[sj]),
            sustain_actuator=int(sustain_act),
            arm_qpos={s: model.jnt_qposadr[arm_j[s]].copy() for s in SIDES},
            arm_dof={s: model.jnt_dofadr[arm_j[s]].copy() for s in SIDES},
            hand_actuators=hand_act,
            actuator_ids=act,
            fingertip_sites=np.array(
                [[model.site(n).id for n in prefixed(s, FINGERTIP_SITES)] for s in SIDES]
            ),
            wrist_sites=np.array([model.site(prefixed(s, [WRIST_SITE])[0]).id for s in SIDES]),
        )


_INDEX_CACHE: dict[int, tuple[mujoco.MjModel, SceneIndex]] = {}


def scene_index(model: mujoco.MjModel) -> SceneIndex:
    """``SceneIndex.from_model``, cached per model object (the cache keeps the model alive)."""
    hit = _INDEX_CACHE.get(id(model))
    if hit is None or hit[0] is not model:
        hit = (model, SceneIndex.from_model(model))
        _INDEX_CACHE[id(model)] = hit
    return hit[1]


def key_states(model: mujoco.MjModel, data: mujoco.MjData, index: SceneIndex | None = None) -> np.ndarray:
    """float[88]: each key's depression, 0 at rest … 1 at full travel."""
    idx = index or scene_index(model)
    return np.clip(data.qpos[idx.key_qpos] / idx.key_max_angles, 0.0, 1.0)


def key_activations(
    model: mujoco.MjModel, data: mujoco.MjData, index: SceneIndex | None = None
) -> np.ndarray:
    """bool[88]: keys within ``piano_geometry.ACTIVATION_THRESHOLD`` (0.5°) of full travel."""
    idx = index or scene_index(model)
    return data.qpos[idx.key_qpos] >= idx.key_max_angles - pg.ACTIVATION_THRESHOLD


def sustain_state(model: mujoco.MjModel, data: mujoco.MjData, index: SceneIndex | None = None) -> float:
    """The pedal's normalised position in [0, 1] (1 = fully down)."""
    idx = index or scene_index(model)
    return float(np.clip(data.qpos[idx.sustain_qpos] / SUSTAIN_TRAVEL, 0.0, 1.0))


def sustain_activation(model: mujoco.MjModel, data: mujoco.MjData, index: SceneIndex | None = None) -> bool:
    """Whether the sustain pedal is on (state ≥ ``SUSTAIN_ACTIVATION_THRESHOLD``)."""
    return sustain_state(model, data, index) >= pg.SUSTAIN_ACTIVATION_THRESHOLD
