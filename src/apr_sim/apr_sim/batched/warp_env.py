"""WarpPianoEnv: N piano worlds stepped together on one device with MuJoCo Warp (issue 23).

The same world as ``PianoEnv``: the MjSpec-built model (``env_model``), its control period and
substeps, actuators and tendon coupling, the residual action of Eq. residual_action, PianoMime's
closed-loop IK prior (``batched_ik``), r^G, Φ and the observation layout. Everything between
physics steps is torch on the same device, with no per-world Python loop. Song tables (goal roll,
targets, windows) come from one ``PianoEnv`` built on the host, the single source of the world.

Two interfaces:
* ``step_tensors(residual)`` / ``reset_tensors(seed)``: torch tensors on the device in and out,
  for a trainer that keeps its rollout on the GPU (``apr_learning.rl.collect``);
* ``step`` / ``reset`` (numpy, ``VecPianoEnv``'s API and info fields, auto-reset included), for
  everything else (gym adapter, tests, evaluation).

Where it may differ from ``PianoEnv`` (``tests/test_warp_env.py`` measures it):
* MuJoCo Warp computes in float32 where C MuJoCo uses float64: contact-rich piano physics then
  drifts apart slowly, so key activations agree for most but not all steps of an episode;
* the forearm-collision term tests the two forearms' oriented bounding boxes (the mesh's box and
  the box geom), where ``PianoEnv`` measures the mesh's convex hull with ``mj_geomDistance``:
  conservative (a collision here may be a near miss there), and rare in play;
* ``init_qpos_noise`` draws from torch's generator, not numpy's.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any, ClassVar

import mujoco
import numpy as np
import torch
from apr_hand.features import FeatureStream
from apr_hand.spec import ACTION_DIM, NUM_HAND_ACTUATORS

from apr_sim.batched.batched_ik import BatchedIKPrior
from apr_sim.batched.obb import boxes_overlap
from apr_sim.env.action import residual_to_control
from apr_sim.env.config import EnvConfig
from apr_sim.env.observation import FrameStack
from apr_sim.env.piano_env import ActionError, PianoEnv
from apr_sim.env.piano_state import key_states, sustain_state, write_frame
from apr_sim.env.reward import forearm_reward, key_press_reward, sustain_reward
from apr_sim.env.step_info import STEP_INFO, batched_info
from apr_sim.world.ik import TARGET_SITES
from apr_sim.world.piano_geometry import SUSTAIN_ACTIVATION_THRESHOLD
from apr_sim.world.songs import Song

NCONMAX = 96
"""Contacts allocated per world (a Stan_1 episode peaks at 27 after a control step)."""
NJMAX = 768
"""Constraint rows allocated per world (the same episode peaks at 243)."""


class WarpBackendError(RuntimeError):
    """MuJoCo Warp is missing or the requested device cannot run it."""


def _import_warp():
    try:
        import mujoco_warp as mjw
        import warp as wp
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise WarpBackendError(
            "the warp env backend needs mujoco-warp and warp-lang (pip install mujoco-warp==4.0.0)"
        ) from exc
    return wp, mjw


def warp_device_name(device: torch.device | str) -> str:
    """Warp's name for a torch device: ``cpu`` or ``cuda:N``."""
    device = torch.device(device)
    if device.type == "cuda":
        return f"cuda:{device.index or 0}"
    if device.type == "cpu":
        return "cpu"
    raise WarpBackendError(f"device {device} cannot run MuJoCo Warp: use cpu or cuda")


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
        wp, mjw = _import_warp()
        self._wp, self._mjw = wp, mjw
        self.device = torch.device(device)
        self._wp_device = warp_device_name(self.device)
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
        with wp.ScopedDevice(self._wp_device):
            self._m = mjw.put_model(model)
            self._d = mjw.put_data(model, mujoco.MjData(model), nworld=num_envs, nconmax=NCONMAX, njmax=NJMAX)
            ik_model = host.ik.model
            self._ik_m = mjw.put_model(ik_model)
            self._ik_d = mjw.put_data(ik_model, mujoco.MjData(ik_model), nworld=num_envs)
        t = wp.to_torch
        d = self._d
        self._qpos, self._qvel, self._ctrl = t(d.qpos), t(d.qvel), t(d.ctrl)
        self._site_xpos, self._geom_xpos, self._geom_xmat = t(d.site_xpos), t(d.geom_xpos), t(d.geom_xmat)
        self._ik_qpos = t(self._ik_d.qpos)
        ik_sites = torch.as_tensor([ik_model.site(s).id for s in TARGET_SITES], device=dev)
        ik_site_xpos, ik_anchor, ik_axis = t(self._ik_d.site_xpos), t(self._ik_d.xanchor), t(self._ik_d.xaxis)

        def ik_kinematics(q: torch.Tensor):
            self._ik_qpos.copy_(q.to(torch.float32))
            with self._on_warp():
                mjw.kinematics(self._ik_m, self._ik_d)
            return ik_site_xpos[:, ik_sites].double(), ik_anchor.double(), ik_axis.double()

        self.ik = BatchedIKPrior(ik_model, ik_kinematics, host.ik.config, device=dev)
        self._copy_task_tables(host)
        self._features = FeatureStream(host.config.control_dt, device=dev)  # the CPU env's, on tensors
        self._stack = FrameStack(
            self.frame_dim, host.config.frame_stack, buffer=torch.zeros(num_envs, self.observation_dim, **f32)
        )
        self._slices = host.layout.obs_slices
        self._t = torch.zeros(num_envs, dtype=torch.long, device=dev)
        self._a_ik = torch.zeros(num_envs, NUM_HAND_ACTUATORS, **f64)
        self._ik_q = torch.zeros(num_envs, self._q0.numel(), **f64)
        self._generator = torch.Generator(device=dev)
        self._graph = None
        if (self.device.type == "cuda") if graph is None else graph:
            self._capture_graph()
        self.reset_tensors(seed=0)

    def _copy_task_tables(self, host: PianoEnv) -> None:
        """The host env's song tables and scene layout (``env.task_tables``), on the device once."""
        dev, model = self.device, host.model
        f32, f64 = dict(dtype=torch.float32, device=dev), dict(dtype=torch.float64, device=dev)
        tables, layout = host.tables, host.layout
        self._goal = torch.as_tensor(tables.goal, **f32)
        self._goal_windows = torch.as_tensor(tables.goal_windows, **f32)
        self._demo_windows = torch.as_tensor(tables.demo_windows, **f32)
        self._fingers = torch.as_tensor(tables.finger_indicators, **f32)
        self._ik_targets = torch.as_tensor(tables.ik_targets(), **f64)  # (T, 12, 3)
        self._demo_tips = torch.as_tensor(tables.demo_fingertips, **f64)
        # Indices and gains.
        self._arm_qpos = torch.as_tensor(layout.arm_qpos, device=dev)
        self._hand_qpos = torch.as_tensor(layout.hand_qpos, device=dev)
        self._act_ids = torch.as_tensor(layout.act_ids, device=dev)
        self._key_qpos = torch.as_tensor(layout.key_qpos, device=dev)
        self._key_max = torch.as_tensor(layout.key_max_angles, **f64)
        self._key_on = torch.as_tensor(layout.key_on_angle, **f64)
        self._sustain_qpos = layout.sustain_qpos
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
        # Forearm boxes: the mesh's bounding box and the box geom, each (centre offset, half-size).
        self._forearm = []
        for side_geoms in layout.forearm_geoms:
            geoms = torch.as_tensor(side_geoms, device=dev)
            aabb = model.geom_aabb[list(side_geoms)]  # (k, 6): centre, half-size in the geom's frame
            self._forearm.append(
                (geoms, torch.as_tensor(aabb[:, :3], **f32), torch.as_tensor(aabb[:, 3:], **f32))
            )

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
        self._ctrl[:, self._act_ids] = act.to(torch.float32)
        self._physics_step()

        qpos = self._qpos.double()
        key_state, key_active = key_states(qpos[:, self._key_qpos], self._key_max, self._key_on)
        sustain = sustain_state(qpos[:, self._sustain_qpos])
        goal_row = self._goal[t].double()
        goal_keys = goal_row[:, :-1] > 0.5
        # r^G's terms: env.reward's functions, batched (the CPU env calls them on one env)
        r_key = key_press_reward(goal_keys, key_state, key_active)
        r_sustain = sustain_reward(goal_row[:, -1], (sustain >= SUSTAIN_ACTIVATION_THRESHOLD).double())
        collide = self._forearms_collide()
        r_forearm = forearm_reward(collide).double()
        reward = r_key + r_sustain + r_forearm

        hand_joints = qpos[:, self._hand_qpos]  # (N, 2, 24)
        sites = self._site_xpos[:, self._site_ids].double().reshape(n, 2, 6, 3)
        heights = sites[:, :, 1:, 2] - sites[:, :, :1, 2]
        phi = self._features.push(hand_joints, heights)
        out: dict[str, torch.Tensor] = {
            "t": t.clone(),
            "reward_key": r_key,
            "reward_sustain": r_sustain,
            "reward_forearm": r_forearm,
            "key_activation": key_active,
            "goal_keys": goal_keys,
            "sustain_activation": sustain >= 0.5,
            "goal_sustain": goal_row[:, -1] > 0.5,
            "apr_features": phi,
            "hand_joints": hand_joints,
            "fingertips": sites[:, :, 1:].clone(),
            "demo_fingertips": self._demo_tips[t],
            "ik_action": a_ik.clone(),
            "reward": reward,
            "key_state": key_state,
            "sustain_state": sustain,
        }
        self._t = t + 1
        terminated = self._t >= self.num_steps
        nxt = torch.clamp(self._t, max=self.num_steps - 1)
        self._a_ik = self._solve_prior(nxt)
        out["final_observation"] = self._stack.push(self._frame(nxt, key_state, sustain))
        out["obs"] = out["final_observation"].clone()
        out["terminated"] = terminated
        out["truncated"] = torch.zeros_like(terminated)
        out["done"] = terminated.clone()
        out["reset_apr_features"] = phi.clone()
        if bool(terminated.any()):
            out["obs"], reset_phi = self._reset_rows(terminated)
            out["reset_apr_features"] = torch.where(terminated[:, None, None], reset_phi, phi)
        return out

    def world_state(self, world: int) -> dict[str, np.ndarray]:
        """Copies of world ``world``'s qpos, qvel and ctrl (the last step's), its float32 state read as
        float64 (to put a host ``PianoEnv`` in the very same state: ``tests/test_warp_parity_state.py``)."""
        return {k: v[world].double().cpu().numpy() for k, v in
                (("qpos", self._qpos), ("qvel", self._qvel), ("ctrl", self._ctrl))}  # fmt: skip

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
        self._graph = None

    def __enter__(self) -> WarpPianoEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- internals --------------------------------------------------------------------------------

    def _physics_step(self) -> None:
        """n_substeps MuJoCo Warp steps, then kinematics (sites at the new qpos, as PianoEnv's
        mj_kinematics); one CUDA graph launch on a GPU."""
        with self._on_warp():
            if self._graph is None:
                self._run_physics()
            else:
                self._wp.capture_launch(self._graph)

    def _run_physics(self) -> None:
        for _ in range(self.n_substeps):
            self._mjw.step(self._m, self._d)
        self._mjw.kinematics(self._m, self._d)

    def _capture_graph(self) -> None:
        """Compile every kernel (one real control step), then record the control step into a CUDA
        graph: a whole control step becomes one launch. The state is reset before any use."""
        with self._on_warp():
            self._run_physics()
            with self._wp.ScopedCapture() as capture:
                self._run_physics()
        self._graph = capture.graph

    @contextlib.contextmanager
    def _on_warp(self):
        """Warp launches on this env's device, ordered after the torch work already queued and
        before the torch work that follows (Warp and torch run on different CUDA streams and
        share these arrays: without the two waits a torch read could overtake a Warp write). No
        host sync: the streams wait on each other's events. A no-op ordering on the CPU."""
        wp = self._wp
        with wp.ScopedDevice(self._wp_device):
            if self.device.type != "cuda":
                yield
                return
            torch_stream = wp.stream_from_torch(torch.cuda.current_stream(self.device))
            warp_stream = wp.get_stream(self._wp_device)
            warp_stream.wait_stream(torch_stream)
            yield
            torch_stream.wait_stream(warp_stream)

    def _live_ik_q(self) -> torch.Tensor:
        q = self._qpos[:, self._arm_qpos].double()
        return torch.where(self._ik_limited, torch.clamp(q, self._ik_lo, self._ik_hi), q)

    def _solve_prior(self, t: torch.Tensor) -> torch.Tensor:
        _, action = self.ik.solve(self._ik_targets[t], self._live_ik_q())
        return action

    def _frame(self, t: torch.Tensor, key_state: torch.Tensor, sustain: torch.Tensor) -> torch.Tensor:
        f = torch.empty(self.num_envs, self.frame_dim, dtype=torch.float32, device=self.device)
        q_arm, goal, demo = self._qpos[:, self._arm_qpos], self._goal_windows[t], self._demo_windows[t]
        return write_frame(
            f, self._slices, q_arm, key_state, sustain, goal, self._fingers[t], self._a_ik, demo
        )

    def _reset_rows(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Reset the worlds in ``rows`` (N,) bool to step 0; returns the observation (N, obs_dim)
        and Φ (N, 2, 41) of every world (the reset ones' first frame)."""
        wp, mjw = self._wp, self._mjw
        with self._on_warp():
            mjw.reset_data(self._m, self._d, reset=wp.from_torch(rows.to(torch.int32)))
        q = self._q0.expand(self.num_envs, -1)
        if self.config.init_qpos_noise > 0:
            noise = torch.randn(q.shape, generator=self._generator, dtype=torch.float64, device=self.device)
            q = q + self.config.init_qpos_noise * noise
        q = torch.clamp(q, self._q0_lo, self._q0_hi)
        arm = self._qpos[:, self._arm_qpos]
        self._qpos[:, self._arm_qpos] = torch.where(rows[:, None], q.float(), arm)
        with self._on_warp():
            mjw.kinematics(self._m, self._d)
        self._t = torch.where(rows, 0, self._t)
        a_ik = self._solve_prior(torch.clamp(self._t, max=self.num_steps - 1))
        self._a_ik = torch.where(rows[:, None], a_ik, self._a_ik)
        ctrl = self._ctrl[:, self._act_ids[:NUM_HAND_ACTUATORS]]
        self._ctrl[:, self._act_ids[:NUM_HAND_ACTUATORS]] = torch.where(
            rows[:, None], self._a_ik.float(), ctrl
        )
        key_state = key_states(self._qpos[:, self._key_qpos].double(), self._key_max, self._key_on)[0]
        sustain = sustain_state(self._qpos[:, self._sustain_qpos].double())
        obs = self._stack.reset(self._frame(self._t, key_state, sustain), rows)
        hand = self._qpos[:, self._hand_qpos].double()
        sites = self._site_xpos[:, self._site_ids].double().reshape(self.num_envs, 2, 6, 3)
        return obs, self._features.reset(hand, sites[:, :, 1:, 2] - sites[:, :, :1, 2], rows)

    def _forearms_collide(self) -> torch.Tensor:
        """(N,) bool: a left and a right forearm box overlap (module docstring)."""
        (ga, ca, ha), (gb, cb, hb) = self._forearm
        rot_a, rot_b = self._geom_xmat[:, ga], self._geom_xmat[:, gb]  # (N, k, 3, 3)
        cen_a = self._geom_xpos[:, ga] + (rot_a @ ca.unsqueeze(-1)).squeeze(-1)
        cen_b = self._geom_xpos[:, gb] + (rot_b @ cb.unsqueeze(-1)).squeeze(-1)
        n, ka, kb = cen_a.shape[0], cen_a.shape[1], cen_b.shape[1]

        def pairs(x: torch.Tensor, side: int) -> torch.Tensor:  # (N, k, ...) -> (N, ka, kb, ...)
            x = x.unsqueeze(2) if side == 0 else x.unsqueeze(1)
            return x.expand(n, ka, kb, *x.shape[3:])

        hit = boxes_overlap(
            pairs(cen_a, 0), pairs(rot_a, 0), pairs(ha.expand(n, -1, -1), 0),
            pairs(cen_b, 1), pairs(rot_b, 1), pairs(hb.expand(n, -1, -1), 1),
        )  # fmt: skip
        return hit.flatten(1).any(-1)
