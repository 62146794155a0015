"""The task's precomputed tables, public and typed: what every backend of the piano env reads.

``SongTables``: per control step of one song, the goal roll and its windows, the fingertip plan
(the IK prior's targets) and the demonstrator's fingertips. ``SceneLayout``: where the task's
quantities live in the MuJoCo scene (qpos and actuator indices, key activation angles, control
ranges and the residual's gain, the IK model's limits, the sites and forearm geoms the rewards
and Φ read, the observation's component slices). ``PianoEnv`` builds both once and reads its
per-step quantities from them; ``apr_sim.batched.warp_env.WarpPianoEnv`` copies them to its device
(it reads no private attribute of ``PianoEnv``).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from apr_hand.spec import NUM_HAND_ACTUATORS, SIDES

from apr_sim.env import observation as obs_layout
from apr_sim.env.config import EnvConfig
from apr_sim.world.piano_geometry import ACTIVATION_THRESHOLD
from apr_sim.world.scene import SceneIndex
from apr_sim.world.songs import Song, goal_roll, goal_window, num_steps
from apr_sim.world.trajectories import song_demo_fingertips, song_trajectory, trajectory_window

FOREARM_BODY = {"left": "lh_forearm", "right": "rh_forearm"}
"""Each hand's root body; its colliding geoms (contype ≠ 0) are the ones r_forearm checks by
distance (hand-hand contacts are excluded from the physics, so contacts alone would never report one)."""


@dataclass(frozen=True, eq=False)
class SongTables:
    """One song at the env's control rate, T control steps, lookahead H (``EnvConfig``)."""

    num_steps: int
    """T: the song's control steps."""
    goal: np.ndarray
    """(T, 89): g_t, the 88 keys to hold down and the sustain pedal (RoboPianist's goal roll)."""
    goal_windows: np.ndarray
    """(T, (H+1)·89) float32: g_{t:t+H} of each step, flattened (the observation's goal part)."""
    targets: np.ndarray
    """(T, 12, 3): the fingertip plan, wrist and five fingertips of each hand (the IK's targets)."""
    fingering: np.ndarray
    """(T, 2, 5) int: the key each finger is planned on, -1 where none."""
    finger_indicators: np.ndarray
    """(T, 10) float32: 1 where a finger has a key to play."""
    demo_windows: np.ndarray
    """(T, (H+1)·36) float32: the plan's windows t … t+H, flattened (the observation's demo part)."""
    demo_fingertips: np.ndarray
    """(T, 2, 5, 3): the demonstrator's fingertips (PianoMime's tracking target; NaN without one)."""
    ik_lead_steps: int
    """The IK prior aims this many steps ahead (``EnvConfig.ik_lead_steps``)."""
    goal_keys: np.ndarray
    """(T, 88) bool, read-only: the keys g_t holds down (``goal[:, :88] > 0.5``)."""
    goal_key_divisor: np.ndarray
    """(T,) int: how many keys g_t holds down, 1 where none (r_key's mean divides by it)."""

    @classmethod
    def build(cls, song: Song, config: EnvConfig) -> SongTables:
        goal = goal_roll(song, config.control_dt)
        steps = num_steps(song, config.control_dt)
        targets, fingering = song_trajectory(song, steps, config.control_dt, config.trajectory)
        demo = song_demo_fingertips(song, steps, config.control_dt, targets)
        h = config.lookahead
        # a few MB at most: a frame is then copies
        goal_windows = np.stack([goal_window(goal, t, h).ravel() for t in range(steps)]).astype(np.float32)
        demo_windows = np.stack([trajectory_window(targets, t, h).ravel() for t in range(steps)]).astype(
            np.float32
        )
        indicators = (fingering >= 0).reshape(steps, 10).astype(np.float32)
        goal_keys = goal[:, :-1] > 0.5
        count = goal_keys.sum(-1)
        goal_keys.setflags(write=False)  # steps hand out its rows
        return cls(steps, goal, goal_windows, targets, fingering, indicators, demo_windows, demo,
                   config.ik_lead_steps, goal_keys, count + (count == 0))  # fmt: skip

    def ik_target(self, t: int) -> np.ndarray:
        """(12, 3): what the IK prior aims at in step t (``ik_lead_steps`` ahead, held at the end)."""
        return self.targets[min(t + self.ik_lead_steps, self.num_steps - 1)]

    def ik_targets(self) -> np.ndarray:
        """(T, 12, 3): ``ik_target`` of every step."""
        lead = np.minimum(np.arange(self.num_steps) + self.ik_lead_steps, self.num_steps - 1)
        return self.targets[lead]


@dataclass(frozen=True, eq=False)
class SceneLayout:
    """Indices and constants of the task in one scene (``world.env_model``) and IK model."""

    arm_qpos: np.ndarray
    """(54,): qpos of both arms (left then right: 3 forearm slides + 24 hand joints each)."""
    hand_qpos: np.ndarray
    """(2, 24): qpos of each hand's 24 joints (Φ reads them)."""
    arm_joint_ids: np.ndarray
    """(54,): the joints of ``arm_qpos`` (their ranges bound the start pose)."""
    act_ids: np.ndarray
    """(47,): the actuators of the action: 46 hand and forearm ones, then the sustain pedal."""
    key_qpos: np.ndarray
    """(88,): qpos of the keys' hinges."""
    key_max_angles: np.ndarray
    """(88,): each key's full travel (rad)."""
    key_on_angle: np.ndarray
    """(88,): the angle from which a key counts as active (``scene.key_activations``' rule)."""
    sustain_qpos: int
    """qpos of the sustain pedal."""
    ctrl_lo: np.ndarray
    """(47,): actuator control ranges, lower ends."""
    ctrl_hi: np.ndarray
    """(47,): upper ends."""
    residual_gain: np.ndarray
    """(46,): the residual per unit δa: α·(ctrl range) (``ctrl_range``, PianoMime's) or α."""
    ik_lo: np.ndarray
    """(54,): the IK model's joint ranges, lower ends."""
    ik_hi: np.ndarray
    """(54,): upper ends."""
    ik_limited: np.ndarray
    """(54,) bool: which IK joints have a range."""
    site_ids: np.ndarray
    """(12,): wrist then five fingertip sites of each hand."""
    forearm_geoms: tuple[tuple[int, ...], tuple[int, ...]]
    """Each hand's colliding forearm geoms (r_forearm checks their distance)."""
    obs_slices: dict[str, slice]
    """The observation frame's components by name (``env.observation``)."""

    @classmethod
    def build(
        cls, model: mujoco.MjModel, idx: SceneIndex, ik_model: mujoco.MjModel, config: EnvConfig
    ) -> SceneLayout:
        arm_qpos = np.concatenate([idx.arm_qpos[s] for s in SIDES])
        jnt_of_qpos = {int(model.jnt_qposadr[j]): j for j in range(model.njnt)}
        act_ids = idx.actuator_ids
        ctrl_lo, ctrl_hi = model.actuator_ctrlrange[act_ids, 0], model.actuator_ctrlrange[act_ids, 1]
        hand_range = (ctrl_hi - ctrl_lo)[:NUM_HAND_ACTUATORS]
        gain = config.residual_scale * (
            hand_range if config.residual_mode == "ctrl_range" else np.ones(NUM_HAND_ACTUATORS)
        )
        ik_lo, ik_hi = ik_model.jnt_range.T.copy()
        sites = np.concatenate(
            [np.concatenate([[idx.wrist_sites[h]], idx.fingertip_sites[h]]) for h in range(2)]
        )
        forearm = tuple(
            tuple(g for g in range(model.ngeom)
                  if model.geom_bodyid[g] == model.body(FOREARM_BODY[s]).id and model.geom_contype[g] != 0)
            for s in SIDES
        )  # fmt: skip
        slices, start = {}, 0
        for name, n in obs_layout.component_dims(config.lookahead):
            slices[name], start = slice(start, start + n), start + n
        return cls(
            arm_qpos=arm_qpos,
            hand_qpos=np.stack([idx.arm_qpos[s][3:] for s in SIDES]),
            arm_joint_ids=np.array([jnt_of_qpos[int(a)] for a in arm_qpos]),
            act_ids=act_ids,
            key_qpos=idx.key_qpos,
            key_max_angles=idx.key_max_angles,
            key_on_angle=idx.key_max_angles - ACTIVATION_THRESHOLD,
            sustain_qpos=int(idx.sustain_qpos),
            ctrl_lo=ctrl_lo,
            ctrl_hi=ctrl_hi,
            residual_gain=gain,
            ik_lo=ik_lo,
            ik_hi=ik_hi,
            ik_limited=ik_model.jnt_limited.astype(bool),
            site_ids=sites,
            forearm_geoms=forearm,  # type: ignore[arg-type]
            obs_slices=slices,
        )
