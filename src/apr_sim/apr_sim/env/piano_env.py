"""PianoEnv: two Shadow Hands play a song; residual actions on top of the IK prior (paper Sec. III-A).

Step t (20 Hz): a_{1:46} = clip(a^IK_t + α·s ⊙ δa_{1:46}), a_47 from δa_47 (paper Eq.
residual_action; s = the actuators' ctrl ranges in the default ``ctrl_range`` mode, PianoMime's)
→ 10 physics steps of 5 ms → key activations and r^G against goal row t → t + 1, then a^IK_{t+1}
from the new simulator state (closed loop, the default). The episode terminates after the song's
last control step. Observation layout: ``observation``.

The step is the task's shared pieces (``action``, ``task_step``, ``auto_reset``, ``observation``,
``apr_hand.features``) on numpy, around one world of ``physics.MujocoPhysics`` (MuJoCo C, float64)
and the quadprog IK prior (``world.ik``); ``batched.warp_env.WarpPianoEnv`` runs the same pieces on
torch batches of MuJoCo Warp worlds (docs/world.md, "Where each piece of the task lives").
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from apr_hand.features import FeatureStream
from apr_hand.spec import ACTION_DIM, NUM_HAND_ACTUATORS

from apr_sim.env import observation as obs_layout
from apr_sim.env.action import residual_to_control
from apr_sim.env.auto_reset import advance
from apr_sim.env.config import EnvConfig
from apr_sim.env.observation import FrameStack
from apr_sim.env.physics import MujocoPhysics
from apr_sim.env.piano_state import write_frame
from apr_sim.env.task_step import PianoJoints, read_piano, score_step, tip_heights
from apr_sim.env.task_tables import SceneLayout, SongTables
from apr_sim.world.env_model import env_model
from apr_sim.world.forearm import ik_hands_model
from apr_sim.world.ik import IKPrior
from apr_sim.world.scene import TIMESTEP, scene_index
from apr_sim.world.songs import Song, load_song


class ActionError(ValueError):
    """A residual action of the wrong shape or with NaN/inf."""


def contiguous_or_indices(indices: np.ndarray) -> slice | np.ndarray:
    """A slice when ``indices`` are one ascending run (the scene's usual layout): indexing with it
    reads the same numbers as the index array, without numpy's fancy-indexing cost per step."""
    indices = np.asarray(indices)
    if indices.ndim == 1 and indices.size and np.all(np.diff(indices) == 1):
        return slice(int(indices[0]), int(indices[-1]) + 1)
    return indices


def check_residual(residual: np.ndarray) -> np.ndarray:
    """The residual δa as float64 (47,); ActionError when its shape is wrong or it holds NaN/inf."""
    residual = np.asarray(residual, dtype=np.float64)
    if residual.shape != (ACTION_DIM,) or not np.isfinite(residual).all():
        raise ActionError(f"residual action must be finite float[{ACTION_DIM}], got shape {residual.shape}")
    return residual


class PianoEnv:
    """Single piano environment (see module docstring): gymnasium's reset/step API."""

    action_dim: int = ACTION_DIM

    def __init__(
        self,
        song: Song | str | Path,
        *,
        songs_dir: str | Path | None = None,
        config: EnvConfig | None = None,
    ):
        self.config = config = config if config is not None else EnvConfig()
        self.song = song if isinstance(song, Song) else load_song(song, songs_dir)
        n_sub = round(config.control_dt / TIMESTEP)
        if abs(n_sub * TIMESTEP - config.control_dt) > 1e-9 or n_sub < 1:
            raise ValueError(f"control_dt must be a multiple of the {TIMESTEP} s physics step")
        self.n_substeps = n_sub
        self.model = env_model(config.physics)
        self.data = mujoco.MjData(self.model)
        self.index = scene_index(self.model)
        self.tables = tables = SongTables.build(self.song, config)
        self.goal, self.num_steps, self.targets = tables.goal, tables.num_steps, tables.targets
        self.fingering, self.finger_indicators = tables.fingering, tables.finger_indicators
        self.demo_fingertips = tables.demo_fingertips
        self._goal_windows, self._demo_windows = tables.goal_windows, tables.demo_windows
        ik_model = ik_hands_model(config.physics.forearm_slides)  # the world's slides as limits
        self.ik = IKPrior(config.ik, model=ik_model)
        self.frame_dim = sum(n for _, n in obs_layout.component_dims(config.lookahead))
        self.observation_dim = config.frame_stack * self.frame_dim
        self._stack = FrameStack(self.frame_dim, config.frame_stack)
        self._frame = np.zeros(self.frame_dim, dtype=np.float32)
        self.layout = layout = SceneLayout.build(self.model, self.index, ik_model, config)
        # The hot path reads these under short names (the same arrays as the layout's).
        self._slices = layout.obs_slices
        self._arm_qpos, self._hand_qpos, self._act_ids = layout.arm_qpos, layout.hand_qpos, layout.act_ids
        # Per-step reads and writes through slices where the scene's indices are runs (same numbers).
        self._act_at = contiguous_or_indices(self._act_ids)
        self._key_at = contiguous_or_indices(layout.key_qpos)
        self._arm_at = contiguous_or_indices(self._arm_qpos)
        self._key_on_angle, self._ctrl_lo, self._ctrl_hi = layout.key_on_angle, layout.ctrl_lo, layout.ctrl_hi
        self._residual_gain = layout.residual_gain
        self._ik_lo, self._ik_hi, self._ik_limited = layout.ik_lo, layout.ik_hi, layout.ik_limited
        self._ik_all_limited = bool(layout.ik_limited.all())  # the world's joints all have ranges
        self._site_ids = layout.site_ids
        self.physics = MujocoPhysics(self.model, self.data, n_sub, layout.forearm_geoms)
        self._piano_joints = PianoJoints(
            self._key_at, self.index.sustain_qpos, self.index.key_max_angles, self._key_on_angle
        )
        self._ik_cache: np.ndarray | None = None
        self._ik_q0: np.ndarray | None = None
        self._a_ik = np.zeros(NUM_HAND_ACTUATORS)  # a^IK of step self._t
        self._phi_stream = FeatureStream(config.control_dt)
        self._t = 0
        self._action = np.zeros(ACTION_DIM)

    # --- public API -------------------------------------------------------------------------------

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Hands at the IK solution of step 0, keys up, pedal up; returns (obs, info)."""
        rng = np.random.default_rng(seed)
        physics = self.physics
        physics.reset()
        q0 = self.start_pose()
        q = q0.copy()
        if self.config.init_qpos_noise > 0:
            q += rng.normal(0.0, self.config.init_qpos_noise, q.shape)
        lo, hi = self.model.jnt_range[self.layout.arm_joint_ids].T
        physics.qpos[self._arm_qpos] = np.clip(q, lo, hi)
        physics.forward()
        self.ik.reset(q0)
        if self._ik_cache is None and self.config.ik_loop == "cached":
            self._ik_cache = self._compute_ik_all(q0)
            self.ik.reset(q0)
        self._t = 0
        self._a_ik = self._solve_prior(0)
        physics.ctrl[self._act_ids[:NUM_HAND_ACTUATORS]] = self._a_ik
        obs = self._stack.reset(self._make_frame(0))
        phi = self._phi_stream.reset(self._hand_joints(), self._tip_heights())
        info = {"apr_features": phi, "hand_joints": self._hand_joints(), "t": 0}
        return obs, info

    def prior_residual(self) -> np.ndarray:
        """δa (47,) that plays the IK prior alone at the current step, the pedal following the goal."""
        return self.residual_for_sustain(float(self.goal[min(self._t, self.num_steps - 1), -1]))

    def residual_for_sustain(self, pedal: float) -> np.ndarray:
        """The residual δa (47,) that leaves a^IK unchanged and commands the pedal to ``pedal`` ∈ [0, 1]
        (the IK prior alone, with the pedal following the goal)."""
        residual = np.zeros(ACTION_DIM)
        residual[NUM_HAND_ACTUATORS] = (
            2.0 * pedal - 1.0 if self.config.residual_mode == "ctrl_range" else pedal
        )
        return residual

    def step(self, residual: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply the residual δa (47,), simulate one control step, return (obs, r^G, term, trunc, info)."""
        residual = check_residual(residual)
        if self._t >= self.num_steps:
            raise RuntimeError("episode is over: call reset()")
        t = self._t
        a_ik = self._a_ik
        act = residual_to_control(self._action, a_ik, residual, self._residual_gain, self._ctrl_lo,
                                  self._ctrl_hi, self.config.residual_mode)  # fmt: skip
        physics = self.physics
        physics.ctrl[self._act_at] = act
        physics.step()  # then the sites at the new qpos (fingertips, Φ's heights, the IK read them)

        collide = physics.forearms_collide()
        tables = self.tables
        score = score_step(physics.qpos, tables.goal_keys[t], self.goal[t, -1], tables.goal_key_divisor[t],
                           collide, self._piano_joints)  # fmt: skip
        key_state, key_active, sustain = score.key_state, score.key_active, score.sustain
        self._t, terminated, row = advance(t, self.num_steps)
        self._a_ik = self._solve_prior(row)
        obs = self._stack.push(self._make_frame(row, key_state, sustain))
        hand_joints = self._hand_joints()
        sites = self._sites()  # read once: Φ's heights and the fingertips
        info = {
            "t": t,
            "reward_terms": score.terms,
            "key_activation": key_active,  # a new array each step (a comparison's result)
            "sustain_activation": sustain >= 0.5,
            "goal_keys": score.goal_keys.copy(),  # a row of the song's read-only table
            "goal_sustain": bool(score.goal_sustain > 0.5),
            "forearm_collision": collide,
            "apr_features": self._phi_stream.push(hand_joints, self._tip_heights(sites)),
            "hand_joints": hand_joints,
            "fingertips": sites[:, 1:].copy(),
            "demo_fingertips": self.demo_fingertips[t].copy(),
            "ik_action": a_ik.copy(),
            "action": act.copy(),
        }
        return obs, score.reward, terminated, False, info

    @property
    def prior_action(self) -> np.ndarray:
        """a^IK (46,) of the next step (the one the observation shows and ``step`` will apply)."""
        return self._a_ik.copy()

    @property
    def t(self) -> int:
        """Index of the next control step."""
        return self._t

    # --- internals --------------------------------------------------------------------------------

    def _ik_target(self, t: int) -> np.ndarray:
        return self.tables.ik_target(t)

    def start_pose(self) -> np.ndarray:
        """(54,): the IK solution converged on step 0's targets from the IK's start posture, the
        arms' pose at reset (in the IK model's joint order; computed once per env)."""
        if self._ik_q0 is None:
            self.ik.reset()
            for _ in range(20):
                self.ik.solve(self._ik_target(0))
            self._ik_q0 = self.ik.q.copy()
        return self._ik_q0

    def _compute_ik_all(self, q0: np.ndarray) -> np.ndarray:
        self.ik.reset(q0)
        return np.stack([self.ik.solve(self._ik_target(t)) for t in range(self.num_steps)])

    def _live_ik_q(self) -> np.ndarray:
        """The simulator's arm joints (54,) in the IK model's order, clipped into its joint limits
        (contacts can push a joint a hair past its limit; the QP's limit rows must stay feasible)."""
        q = self.physics.qpos[self._arm_at]
        clipped = np.minimum(np.maximum(q, self._ik_lo), self._ik_hi)
        return clipped if self._ik_all_limited else np.where(self._ik_limited, clipped, q)

    def _solve_prior(self, t: int) -> np.ndarray:
        """a^IK_t per ``config.ik_loop``: from the live sim state (closed), from the IK's own last
        solution (open), or cached per song."""
        if self._ik_cache is not None:
            return self._ik_cache[t]
        live = self._live_ik_q() if self.config.ik_loop == "closed" else None
        return self.ik.solve(self._ik_target(t), live)

    def _make_frame(
        self, t: int, key_state: np.ndarray | None = None, sustain: float | None = None
    ) -> np.ndarray:
        q = self.physics.qpos
        if key_state is None:
            key_state, _, sustain = read_piano(q, self._piano_joints)
        goal, fingers, demo = self._goal_windows[t], self.finger_indicators[t], self._demo_windows[t]
        return write_frame(self._frame, self._slices, q[self._arm_at], key_state, sustain, goal, fingers,
                           self._a_ik, demo)  # fmt: skip

    def _hand_joints(self) -> np.ndarray:
        """(2, 24) hand joint angles, left then right (a copy)."""
        if isinstance(self._arm_at, slice):  # one run of 2 × 27: forearm slides 0-2, hand joints 3-26
            return self.physics.qpos[self._arm_at].reshape(2, -1)[:, 3:].copy()
        return self.physics.qpos[self._hand_qpos].copy()

    def _sites(self) -> np.ndarray:
        """(2, 6, 3) world positions of each hand's wrist, thumb..little sites (a copy)."""
        return self.physics.site_xpos[self._site_ids].reshape(2, 6, 3)

    def _tip_heights(self, sites: np.ndarray | None = None) -> np.ndarray:
        """z_tip − z_wrist (2, 5) (``task_step.tip_heights``) of the sites ``_sites()`` (read now
        unless given)."""
        return tip_heights(self._sites() if sites is None else sites)
