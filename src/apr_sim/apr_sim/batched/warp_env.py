"""WarpPianoEnv: N piano worlds stepped together on one device with MuJoCo Warp (issue 23).

The same world and the same task as ``PianoEnv``, from the same code: the task's pieces
(``env.action``, ``env.task_step``, ``env.piano_state``, ``env.reward``, ``env.observation``,
``env.auto_reset``, ``apr_hand.features``) run here on torch batches where ``PianoEnv`` runs them on
numpy; the song tables and scene layout are the host ``PianoEnv``'s public ``tables`` / ``layout``,
copied to the device once. What differs is the physics (``batched.warp_physics.WarpPhysics``: N
float32 worlds, one CUDA graph per control step) and the IK solve (``batched.batched_ik``, the same
QP as ``world.ik``'s). Everything between physics steps is torch on the device, with no per-world
Python loop.

Two interfaces:
* ``step_tensors(residual)`` / ``reset_tensors(seed)``: torch tensors on the device in and out,
  for a trainer that keeps its rollout on the GPU (``apr_learning.rl.collect``);
* ``step`` / ``reset`` (numpy, ``VecPianoEnv``'s API and info fields, auto-reset included), for
  everything else (gym adapter, tests, evaluation).

Where it may differ from ``PianoEnv`` (``tests/test_warp_parity_state.py`` checks each quantity from
one state; ``bench/warp_parity.py`` measures whole episodes):
* MuJoCo Warp computes in float32 where C MuJoCo uses float64, and its contact solver differs:
  contact-rich piano physics drifts apart slowly, so key activations agree for most but not all
  steps of an episode;
* the forearm-collision term tests oriented bounding boxes (``WarpPhysics.forearms_collide``)
  where ``PianoEnv`` measures the mesh's convex hull: conservative, and rare in play;
* ``init_qpos_noise`` draws from torch's generator, not numpy's.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import mujoco
import numpy as np
import torch
from apr_hand.features import FeatureStream
from apr_hand.spec import ACTION_DIM, NUM_HAND_ACTUATORS

from apr_sim.batched.batched_ik import BatchedIKPrior
from apr_sim.batched.warp_physics import (
    WarpBackendError as WarpBackendError,  # re-exported: defined here before
)
from apr_sim.batched.warp_physics import WarpPhysics, import_warp, warp_device_name
from apr_sim.env.action import residual_to_control
from apr_sim.env.auto_reset import advance, finish_step
from apr_sim.env.config import EnvConfig
from apr_sim.env.observation import FrameStack
from apr_sim.env.piano_env import ActionError, PianoEnv
from apr_sim.env.piano_state import write_frame
from apr_sim.env.step_info import STEP_INFO, batched_info
from apr_sim.env.task_step import PianoJoints, read_piano, score_step, tip_heights
from apr_sim.world.ik import TARGET_SITES
from apr_sim.world.songs import Song


class WarpPianoEnv:
    """N worlds of ``song`` on ``device`` (module docstring); an ``apr_sim.env.vec_protocol.DeviceVecEnv``."""

    action_dim: int = ACTION_DIM
    supports_async: ClassVar[bool] = False
    on_device: ClassVar[bool] = True

    def __init__(
        self,
        song: Song | str | Path,
        num_envs: int,
        songs_dir: str | Path | None = None,
        config: EnvConfig | None = None,
        device: torch.device | str = "cpu",
        graph: bool | None = None,
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        wp, mjw = import_warp()
        self.device = torch.device(device)
        warp_device_name(self.device)  # a device Warp cannot run fails here, before the host env is built
        host = PianoEnv(song, songs_dir=songs_dir, config=config)
        if host.config.ik_loop != "closed":
            raise ValueError(
                "the warp backend runs the closed-loop IK prior only (EnvConfig.ik_loop='closed')"
            )
        self.host, self.config, self.song = host, host.config, host.song
        self.num_envs, self.num_steps, self.n_substeps = num_envs, host.num_steps, host.n_substeps
        self.observation_dim, self.frame_dim = host.observation_dim, host.frame_dim
        dev, f32 = self.device, dict(dtype=torch.float32, device=self.device)
        f64 = dict(dtype=torch.float64, device=dev)
        model = host.model
        self.model = model
        self.physics = physics = WarpPhysics(
            model, num_envs, host.n_substeps, host.layout.forearm_geoms, self.device, graph
        )
        with wp.ScopedDevice(physics.wp_device):
            ik_model = host.ik.model
            self._ik_m = mjw.put_model(ik_model)
            self._ik_d = mjw.put_data(ik_model, mujoco.MjData(ik_model), nworld=num_envs)
        t = wp.to_torch
        self._ik_qpos = t(self._ik_d.qpos)
        ik_sites = torch.as_tensor([ik_model.site(s).id for s in TARGET_SITES], device=dev)
        ik_site_xpos, ik_anchor, ik_axis = t(self._ik_d.site_xpos), t(self._ik_d.xanchor), t(self._ik_d.xaxis)

        def ik_kinematics(q: torch.Tensor):
            self._ik_qpos.copy_(q.to(torch.float32))
            with physics.on_warp():
                mjw.kinematics(self._ik_m, self._ik_d)
            return ik_site_xpos[:, ik_sites].double(), ik_anchor.double(), ik_axis.double()

        self.ik = BatchedIKPrior(ik_model, ik_kinematics, host.ik.config, device=dev)
        self._copy_task_tables(host)
        # the CPU env's Φ stream, on tensors of this device
        self._features = FeatureStream(host.config.control_dt, like=torch.zeros(1, **f64))
        self._stack = FrameStack(
            self.frame_dim, host.config.frame_stack, buffer=torch.zeros(num_envs, self.observation_dim, **f32)
        )
        self._slices = host.layout.obs_slices
        self._t = torch.zeros(num_envs, dtype=torch.long, device=dev)
        self._a_ik = torch.zeros(num_envs, NUM_HAND_ACTUATORS, **f64)
        self._generator = torch.Generator(device=dev)
        self.reset_tensors(seed=0)

    def _copy_task_tables(self, host: PianoEnv) -> None:
        """The host env's song tables and scene layout (``env.task_tables``), on the device once."""
        dev, model = self.device, host.model
        f32, f64 = dict(dtype=torch.float32, device=dev), dict(dtype=torch.float64, device=dev)
        tables, layout = host.tables, host.layout
        self._goal = torch.as_tensor(tables.goal, **f32)
        self._goal_keys = torch.as_tensor(np.array(tables.goal_keys), device=dev)
        self._goal_key_divisor = torch.as_tensor(tables.goal_key_divisor, device=dev)
        self._goal_windows = torch.as_tensor(tables.goal_windows, **f32)
        self._demo_windows = torch.as_tensor(tables.demo_windows, **f32)
        self._fingers = torch.as_tensor(tables.finger_indicators, **f32)
        self._ik_targets = torch.as_tensor(tables.ik_targets(), **f64)  # (T, 12, 3)
        self._demo_tips = torch.as_tensor(tables.demo_fingertips, **f64)
        # Indices and gains.
        self._arm_qpos = torch.as_tensor(layout.arm_qpos, device=dev)
        self._hand_qpos = torch.as_tensor(layout.hand_qpos, device=dev)
        self._act_ids = torch.as_tensor(layout.act_ids, device=dev)
        self._piano_joints = PianoJoints(
            torch.as_tensor(layout.key_qpos, device=dev),
            layout.sustain_qpos,
            torch.as_tensor(layout.key_max_angles, **f64),
            torch.as_tensor(layout.key_on_angle, **f64),
        )
        self._ctrl_lo = torch.as_tensor(layout.ctrl_lo, **f64)
        self._ctrl_hi = torch.as_tensor(layout.ctrl_hi, **f64)
        self._gain = torch.as_tensor(layout.residual_gain, **f64)
        self._ik_lo = torch.as_tensor(layout.ik_lo, **f64)
        self._ik_hi = torch.as_tensor(layout.ik_hi, **f64)
        self._ik_limited = torch.as_tensor(layout.ik_limited, device=dev)
        self._site_ids = torch.as_tensor(layout.site_ids, device=dev)
        self._q0 = torch.as_tensor(host.start_pose(), **f64)
        lo, hi = model.jnt_range[layout.arm_joint_ids].T
        self._q0_lo, self._q0_hi = torch.as_tensor(lo, **f64), torch.as_tensor(hi, **f64)

    # --- device API -------------------------------------------------------------------------------

    def reset_tensors(self, seed: int | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Every world at step 0 (the IK start pose, keys and pedal up); (obs (N, obs_dim), info)."""
        if seed is not None:
            self._generator.manual_seed(int(seed))
        everyone = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        obs, phi = self._reset_rows(everyone)
        return obs, {"apr_features": phi, "t": self._t.clone()}

    def step_tensors(self, residual: torch.Tensor) -> dict[str, torch.Tensor]:
        """Apply residuals (N, 47), simulate one control step in every world, auto-reset the worlds
        whose song ended. Returns device tensors: obs, reward, terminated, truncated, done,
        final_observation and every ``step_info.STEP_INFO`` field by its flat name, plus
        ``reset_apr_features`` (as ``VecPianoEnv``) and the key and pedal states the reward read
        (``key_state`` (N, 88), ``sustain_state`` (N,))."""
        n = self.num_envs
        if residual.shape != (n, ACTION_DIM):
            raise ActionError(f"residuals must be ({n}, {ACTION_DIM}), got {tuple(residual.shape)}")
        residual = residual.to(device=self.device, dtype=torch.float64)
        if not bool(torch.isfinite(residual).all()):
            raise ActionError("residual actions hold NaN/inf")
        t = self._t
        a_ik = self._a_ik
        act = torch.empty(n, ACTION_DIM, dtype=torch.float64, device=self.device)
        act = residual_to_control(act, a_ik, residual, self._gain, self._ctrl_lo, self._ctrl_hi,
                                  self.config.residual_mode)  # fmt: skip
        physics = self.physics
        physics.ctrl[:, self._act_ids] = act.to(torch.float32)
        physics.step()

        qpos = physics.qpos.double()
        goal_sustain = self._goal[t, -1].double()
        score = score_step(qpos, self._goal_keys[t], goal_sustain, self._goal_key_divisor[t],
                           physics.forearms_collide(), self._piano_joints)  # fmt: skip
        key_state, key_active, sustain = score.key_state, score.key_active, score.sustain

        hand_joints = qpos[:, self._hand_qpos]  # (N, 2, 24)
        sites = self._sites()
        phi = self._features.push(hand_joints, tip_heights(sites))
        out: dict[str, torch.Tensor] = {
            "t": t.clone(),
            "reward_key": score.terms["key"],
            "reward_sustain": score.terms["sustain"],
            "reward_forearm": score.terms["forearm"],
            "key_activation": key_active,
            "goal_keys": score.goal_keys,
            "sustain_activation": sustain >= 0.5,
            "goal_sustain": score.goal_sustain > 0.5,
            "apr_features": phi,
            "hand_joints": hand_joints,
            "fingertips": sites[:, :, 1:].clone(),
            "demo_fingertips": self._demo_tips[t],
            "ik_action": a_ik.clone(),
            "reward": score.reward,
            "key_state": key_state,
            "sustain_state": sustain,
        }
        self._t, terminated, nxt = advance(t, self.num_steps)
        self._a_ik = self._solve_prior(nxt)
        terminal_obs = self._stack.push(self._frame(nxt, key_state, sustain))
        truncated = torch.zeros_like(terminated)  # songs end by termination only
        out.update(finish_step(terminal_obs, phi, terminated, truncated, self._reset_rows))
        out["terminated"], out["truncated"] = terminated, truncated
        return out

    def world_state(self, world: int) -> dict[str, np.ndarray]:
        """Copies of world ``world``'s qpos, qvel and ctrl (the last step's), its float32 state read as
        float64 (to put a host ``PianoEnv`` in the very same state: ``tests/test_warp_parity_state.py``)."""
        p = self.physics
        state = {"qpos": p.qpos, "qvel": p.qvel, "ctrl": p.ctrl}
        return {k: v[world].double().cpu().numpy() for k, v in state.items()}

    @property
    def prior_action(self) -> np.ndarray:
        """a^IK (N, 46) of each world's next step (``PianoEnv.prior_action``, batched)."""
        return self._a_ik.cpu().numpy().copy()

    # --- VecPianoEnv API (numpy) ------------------------------------------------------------------

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.reset_tensors(seed)
        return obs.cpu().numpy(), {k: v.cpu().numpy() for k, v in info.items()}

    def step(self, residuals: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """``VecPianoEnv.step``: numpy in and out, info nested as ``PianoEnv.step``'s."""
        step = self.step_tensors(torch.from_numpy(np.asarray(residuals, dtype=np.float32)))
        out = {k: v.cpu().numpy() for k, v in step.items()}
        info = batched_info({f.name: out[f.name].astype(f.dtype) for f in STEP_INFO})
        for extra in ("done", "key_state", "sustain_state", "final_observation", "reset_apr_features"):
            info[extra] = out[extra]
        info["final_info"] = {"mask": out["done"], "observation": out["final_observation"]}
        return out["obs"], out["reward"], out["terminated"], out["truncated"], info

    def close(self) -> None:
        self.physics.close()

    def __enter__(self) -> WarpPianoEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- internals --------------------------------------------------------------------------------

    def _live_ik_q(self) -> torch.Tensor:
        q = self.physics.qpos[:, self._arm_qpos].double()
        return torch.where(self._ik_limited, torch.clamp(q, self._ik_lo, self._ik_hi), q)

    def _solve_prior(self, t: torch.Tensor) -> torch.Tensor:
        _, action = self.ik.solve(self._ik_targets[t], self._live_ik_q())
        return action

    def _frame(self, t: torch.Tensor, key_state: torch.Tensor, sustain: torch.Tensor) -> torch.Tensor:
        f = torch.empty(self.num_envs, self.frame_dim, dtype=torch.float32, device=self.device)
        q_arm, goal, demo = self.physics.qpos[:, self._arm_qpos], self._goal_windows[t], self._demo_windows[t]
        return write_frame(
            f, self._slices, q_arm, key_state, sustain, goal, self._fingers[t], self._a_ik, demo
        )

    def _reset_rows(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Reset the worlds in ``rows`` (N,) bool to step 0; returns the observation (N, obs_dim)
        and Φ (N, 2, 41) of every world (the reset ones' first frame)."""
        physics = self.physics
        physics.reset(rows)
        q = self._q0.expand(self.num_envs, -1)
        if self.config.init_qpos_noise > 0:
            noise = torch.randn(q.shape, generator=self._generator, dtype=torch.float64, device=self.device)
            q = q + self.config.init_qpos_noise * noise
        q = torch.clamp(q, self._q0_lo, self._q0_hi)
        arm = physics.qpos[:, self._arm_qpos]
        physics.qpos[:, self._arm_qpos] = torch.where(rows[:, None], q.float(), arm)
        physics.forward()
        self._t = torch.where(rows, 0, self._t)
        a_ik = self._solve_prior(torch.clamp(self._t, max=self.num_steps - 1))
        self._a_ik = torch.where(rows[:, None], a_ik, self._a_ik)
        ctrl = physics.ctrl[:, self._act_ids[:NUM_HAND_ACTUATORS]]
        physics.ctrl[:, self._act_ids[:NUM_HAND_ACTUATORS]] = torch.where(
            rows[:, None], self._a_ik.float(), ctrl
        )
        key_state, _, sustain = read_piano(physics.qpos.double(), self._piano_joints)
        obs = self._stack.reset(self._frame(self._t, key_state, sustain), rows)
        hand = physics.qpos[:, self._hand_qpos].double()
        return obs, self._features.reset(hand, tip_heights(self._sites()), rows)

    def _sites(self) -> torch.Tensor:
        """(N, 2, 6, 3) float64: each world's wrist, thumb..little sites (``PianoEnv._sites``)."""
        return self.physics.site_xpos[:, self._site_ids].double().reshape(self.num_envs, 2, 6, 3)
