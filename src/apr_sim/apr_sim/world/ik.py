"""IK prior: QP inverse kinematics from fingertip/wrist targets to the 46 actuator targets a^IK.

Default = PianoMime's formulation (``single_task/controller/qp_solver.py``, facts in
``shared/notes/pianomime-robopianist-facts.md`` §1), which the paper's residual setup adopts:

* one QP over Δq per control step, no iterations: ½‖W(JΔq − e)‖² + (damping + μ)‖Δq‖² with
  μ = lm_damping·‖W e‖² (mink's task objective is exactly this), W = 1e4 on every fingertip
  coordinate and (1e-8, 10, 1e-12) on the wrist (so only wrist y is, weakly, tracked),
  damping = lm_damping = 1e-6, joint limits as the remaining range;
* closed loop: the env hands ``solve`` the simulator's current joint positions every step, so the
  Jacobian, the errors and the limits are those of the live state (``PianoEnv``'s
  ``ik_loop = "closed"``).

No posture or coupling task: the redundant hand's null space is left to the minimum-norm step, the
"mathematically optimal but unnatural" prior the paper's APR regularises. ``IKConfig.relaxed()``
keeps this project's earlier prior (a pull toward ``REST_POSTURE``, a J1 = J2 coupling task,
isotropic wrist targets, two warm-started iterations) as a named ablation option.

The QP runs on the hands-only model (``apr_sim.world.forearm.ik_hands_model()``: ``hands_model()``
with the world's forearm slide ranges, nv = 54, no piano keys: 3-6x faster than solving on the scene).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from typing import Final

import mink
import mujoco
import numpy as np
import quadprog
from apr_hand.constants import CONTROL_DT
from apr_hand.spec import (
    FINGERTIP_SITES,
    NUM_ACTUATORS_PER_HAND,
    NUM_ARM_JOINTS,
    NUM_HAND_ACTUATORS,
    PREFIX,
    SIDES,
    WRIST_SITE,
    Side,
)

from apr_sim.world.forearm import ik_hands_model

NUM_TARGETS: Final[int] = 12  # 10 fingertips + 2 wrists
# Target row order used everywhere (IK, demonstrator trajectories): per hand (left, right),
# the wrist first, then thumb..little (PianoMime's column order).
TARGET_SITES: Final[tuple[str, ...]] = tuple(
    PREFIX[s] + n for s in SIDES for n in (WRIST_SITE, *FINGERTIP_SITES)
)

# The relaxed prior's pianist posture (rad): fingers gently curled, thumb slightly opposed.
# Unlisted joints rest at 0. Used only by ``IKConfig.relaxed()`` (posture target and start pose).
REST_POSTURE: Final[dict[str, float]] = {
    **{f"{f}J3": 0.35 for f in ("FF", "MF", "RF", "LF")},
    **{f"{f}J2": 0.45 for f in ("FF", "MF", "RF", "LF")},
    **{f"{f}J1": 0.45 for f in ("FF", "MF", "RF", "LF")},
    "THJ5": 0.3,
    "THJ4": 0.6,
    "THJ1": 0.2,
}


class IKTargetError(ValueError):
    """IK targets of the wrong shape or not finite."""


@dataclass(frozen=True)
class IKConfig:
    """Weights and solver settings of the IK prior (defaults: PianoMime's QP, see module docstring)."""

    fingertip_cost: float = 1e4
    """W of each fingertip coordinate (PianoMime: 1e4)."""
    wrist_cost: tuple[float, float, float] = (1e-8, 10.0, 1e-12)
    """W of the wrist target's x, y, z (PianoMime: 1e4·(1e-12, 1e-3, 1e-16); only y matters)."""
    posture_cost: float = 0.0
    """Cost pulling every joint toward REST_POSTURE (0: none, as PianoMime; relaxed: 0.02)."""
    coupling_cost: float = 0.0
    """Cost of q_J1 - q_J2 on the tendon-coupled long fingers (0: none, as PianoMime; relaxed: 0.3)."""
    iterations: int = 1
    """QP solves per control step (PianoMime: 1)."""
    dt: float = CONTROL_DT
    """Integration step of the differential IK (the control period)."""
    damping: float = 1e-6
    """Constant damping on all DoFs (PianoMime: 1e-6)."""
    lm_damping: float = 1e-6
    """Levenberg-Marquardt scale μ = lm_damping·‖W e‖² of the target task (PianoMime: 1e-6)."""
    limit_gain: float = 1.0
    """Fraction of the remaining joint range one step may use (PianoMime: all of it)."""
    start_posture: str = "zero"
    """Pose the first IK solve starts from: ``zero`` (the MJCF's qpos0, clipped to limits, as
    RoboPianist's hands start) or ``rest`` (REST_POSTURE)."""
    solver: str = "quadprog"
    """qpsolvers backend of the ``mink`` path ('quadprog' as PianoMime, or 'daqp')."""
    backend: str = "direct"
    """``direct``: one 27-DoF QP per hand assembled here and solved with quadprog (as PianoMime:
    one QP per hand, μ from that hand's own error), ~3x faster than ``mink``; ``mink``: the same
    objective and limits through mink's ``solve_ik`` on both hands at once (the reference the tests
    compare against; its μ sums both hands' errors)."""

    @classmethod
    def relaxed(cls) -> IKConfig:
        """This project's earlier, hand-designed prior (ablation option; not the paper's)."""
        return cls(
            fingertip_cost=1.0,
            wrist_cost=(0.2, 0.2, 0.2),
            posture_cost=0.02,
            coupling_cost=0.3,
            iterations=2,
            damping=1e-4,
            lm_damping=0.0,
            limit_gain=0.95,
            start_posture="rest",
        )

    def with_(self, **changes) -> IKConfig:
        """A copy with ``changes`` applied."""
        return replace(self, **changes)


class SitePositionTask(mink.Task):
    """Position-only tracking of several sites in one task: error = p_site - p_target (3 rows a site).

    Equivalent to one mink FrameTask per site with zero orientation cost, without building an SE3
    and a 6-row Jacobian per site (the IK runs every control step).
    """

    def __init__(
        self, model: mujoco.MjModel, sites: tuple[str, ...], costs: np.ndarray, lm_damping: float = 0.0
    ):
        """``costs``: (n_sites, 3) weight of each site's x, y, z (or (n_sites,) for all three)."""
        costs = np.broadcast_to(np.asarray(costs, dtype=np.float64).reshape(len(sites), -1), (len(sites), 3))
        super().__init__(cost=costs.ravel().copy(), gain=1.0, lm_damping=lm_damping)
        self._model = model
        self._ids = np.array([model.site(s).id for s in sites])
        self.targets = np.zeros((len(sites), 3))
        self._jac = np.zeros((3 * len(sites), model.nv))

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        return (configuration.data.site_xpos[self._ids] - self.targets).ravel()

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        for row, sid in enumerate(self._ids):
            mujoco.mj_jacSite(self._model, configuration.data, self._jac[3 * row : 3 * row + 3], None, sid)
        return self._jac


class JointCouplingTask(mink.Task):
    """Drives q_a - q_b to zero for pairs of joints (the J1/J2 coupling of a tendon finger)."""

    def __init__(self, model: mujoco.MjModel, pairs: list[tuple[str, str]], cost: float):
        super().__init__(cost=np.full(len(pairs), cost), gain=1.0)
        self._qa = np.array([model.jnt_qposadr[model.joint(a).id] for a, _ in pairs])
        self._qb = np.array([model.jnt_qposadr[model.joint(b).id] for _, b in pairs])
        self._jac = np.zeros((len(pairs), model.nv))
        rows = np.arange(len(pairs))
        self._jac[rows, [model.jnt_dofadr[model.joint(a).id] for a, _ in pairs]] = 1.0
        self._jac[rows, [model.jnt_dofadr[model.joint(b).id] for _, b in pairs]] = -1.0

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        q = configuration.q
        return q[self._qa] - q[self._qb]

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        return self._jac


def joint_to_actuator_matrix(model: mujoco.MjModel) -> np.ndarray:
    """(nu, nq) matrix M with ctrl = M @ q for position actuators on joints and fixed tendons.

    A joint actuator's target is gear · q_joint; a fixed-tendon actuator's is Σ coef · q (for the
    Shadow J0 tendons: q_J1 + q_J2).
    """
    mat = np.zeros((model.nu, model.nq))
    for a in range(model.nu):
        target, gear = model.actuator_trnid[a, 0], model.actuator_gear[a, 0]
        if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
            mat[a, model.jnt_qposadr[target]] = gear
        elif model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_TENDON:
            adr, num = model.tendon_adr[target], model.tendon_num[target]
            for w in range(adr, adr + num):
                mat[a, model.jnt_qposadr[model.wrap_objid[w]]] += gear * model.wrap_prm[w]
        else:
            raise NotImplementedError(f"actuator {model.actuator(a).name}: unsupported transmission")
    return mat


def rest_qpos(model: mujoco.MjModel) -> np.ndarray:
    """qpos of the hands-only model in REST_POSTURE (forearm slides at 0), clipped to limits."""
    q = model.qpos0.copy()
    for side in SIDES:
        for name, value in REST_POSTURE.items():
            jid = model.joint(PREFIX[side] + name).id
            lo, hi = model.jnt_range[jid]
            q[model.jnt_qposadr[jid]] = np.clip(value, lo, hi)
    return q


def start_qpos(model: mujoco.MjModel, posture: str) -> np.ndarray:
    """The IK's start pose: ``zero`` (qpos0 clipped into the limits) or ``rest`` (REST_POSTURE)."""
    if posture == "rest":
        return rest_qpos(model)
    if posture == "zero":
        lo, hi = model.jnt_range.T
        limited = model.jnt_limited.astype(bool)
        return np.where(limited, np.clip(model.qpos0, lo, hi), model.qpos0)
    raise ValueError(f"IKConfig.start_posture {posture!r} unknown: use 'zero' or 'rest'")


UNBOUNDED_STEP: Final[float] = 1e16
"""The box QP's stand-in for the open side of an unlimited joint (quadprog needs a finite bound)."""


def target_weights(config: IKConfig) -> np.ndarray:
    """W (12, 3) of each target site's x, y, z in ``TARGET_SITES`` order."""
    return np.array(
        [config.wrist_cost if s.endswith(WRIST_SITE) else (config.fingertip_cost,) * 3 for s in TARGET_SITES]
    )


@dataclass(frozen=True)
class HandQPLayout:
    """One hand's share of the direct QP (``IKPrior._direct_step``): which dofs it moves, which
    target rows it tracks with which weights, its J1 − J2 coupling rows and its joint limits. The
    single source for the CPU prior and the batched one (``apr_sim.batched.batched_ik``)."""

    dofs: np.ndarray
    """(n,) dof indices of the hand (= qpos indices: the hands model has only hinges and slides)."""
    site_rows: np.ndarray
    """(6,) rows of ``TARGET_SITES`` the hand tracks (wrist, thumb..little)."""
    weights: np.ndarray
    """(18,) W of each tracked site coordinate (``IKConfig.fingertip_cost`` / ``wrist_cost``)."""
    coupling: np.ndarray
    """(4, n) rows of q_J1 − q_J2 for FF, MF, RF, LF (``IKConfig.coupling_cost``)."""
    limited: np.ndarray
    """(n,) bool: the joint has a range."""
    lo: np.ndarray
    """(n,) lower joint limits."""
    hi: np.ndarray
    """(n,) upper joint limits."""

    @cached_property
    def all_limited(self) -> bool:
        """Every joint has a range (the world's hands do): ``step_box`` needs no ``np.where``."""
        return bool(self.limited.all())

    def step_box(self, q_hand: np.ndarray, gain: float) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on Δq at the hand's joints ``q_hand``: −g·(q − q_min) ≤ Δq ≤ g·(q_max − q),
        ±``UNBOUNDED_STEP`` where a joint is unlimited."""
        lower, upper = -gain * (q_hand - self.lo), gain * (self.hi - q_hand)
        if self.all_limited:  # the same floats as the np.where below, two calls fewer a step
            return lower, upper
        return np.where(self.limited, lower, -UNBOUNDED_STEP), np.where(self.limited, upper, UNBOUNDED_STEP)


def hand_qp_layouts(model: mujoco.MjModel, config: IKConfig) -> tuple[HandQPLayout, HandQPLayout]:
    """The (left, right) ``HandQPLayout`` of the two-hand hands-only ``model``."""
    if model.nq != model.nv:
        raise ValueError("the direct IK backend needs a model without free/ball joints")
    costs = target_weights(config)
    layouts = []
    for h, side in enumerate(SIDES):
        dofs = np.array(
            [model.jnt_dofadr[j] for j in range(model.njnt) if model.joint(j).name.startswith(PREFIX[side])]
        )
        local = {int(d): i for i, d in enumerate(dofs)}
        coupling = np.zeros((4, len(dofs)))
        for r, finger in enumerate(("FF", "MF", "RF", "LF")):
            coupling[r, local[int(model.joint(PREFIX[side] + f"{finger}J1").dofadr[0])]] = 1.0
            coupling[r, local[int(model.joint(PREFIX[side] + f"{finger}J2").dofadr[0])]] = -1.0
        rows = np.arange(6 * h, 6 * h + 6)
        jnt = model.dof_jntid[dofs]
        layouts.append(
            HandQPLayout(
                dofs=dofs,
                site_rows=rows,
                weights=costs[rows].ravel(),
                coupling=coupling,
                limited=model.jnt_limited[jnt].astype(bool),
                lo=model.jnt_range[jnt, 0].copy(),
                hi=model.jnt_range[jnt, 1].copy(),
            )
        )
    if len(layouts[0].dofs) != len(layouts[1].dofs):
        raise ValueError("both hands must have the same number of dofs")
    return layouts[0], layouts[1]


class IKPrior:
    """Tracks 12 world-frame targets (per hand: wrist, thumb..little) and returns a^IK (46,).

    ``solve(targets, q)`` starts from joint positions ``q`` (closed loop: the simulator's); without
    ``q`` it continues from its own previous solution (open loop).
    """

    def __init__(self, config: IKConfig = IKConfig(), model: mujoco.MjModel | None = None):
        self.config = config
        self.model = ik_hands_model() if model is None else model
        if self.model.nu != NUM_HAND_ACTUATORS or self.model.nq != 2 * NUM_ARM_JOINTS:
            raise ValueError(
                f"IKPrior needs the two-hand hands-only model (nq=54, nu=46), got nq={self.model.nq}"
            )
        if config.iterations < 1:
            raise ValueError(f"IKConfig.iterations must be >= 1, got {config.iterations}")
        self.configuration = mink.Configuration(self.model)
        self._rest = rest_qpos(self.model)
        self._start = start_qpos(self.model, config.start_posture)
        self._sites = SitePositionTask(
            self.model, TARGET_SITES, target_weights(config), lm_damping=config.lm_damping
        )
        self._tasks: list[mink.Task] = [self._sites]
        if config.posture_cost > 0:
            posture = mink.PostureTask(self.model, cost=config.posture_cost)
            posture.set_target(self._rest)
            self._tasks.append(posture)
        if config.coupling_cost > 0:
            pairs = [
                (PREFIX[s] + f"{f}J1", PREFIX[s] + f"{f}J2") for s in SIDES for f in ("FF", "MF", "RF", "LF")
            ]
            self._tasks.append(JointCouplingTask(self.model, pairs, config.coupling_cost))
        self._limits = [mink.ConfigurationLimit(self.model, gain=config.limit_gain)]
        self._q2ctrl = joint_to_actuator_matrix(self.model)
        self._ctrl_lo = self.model.actuator_ctrlrange[:, 0].copy()
        self._ctrl_hi = self.model.actuator_ctrlrange[:, 1].copy()
        self.site_ids = np.array([self.model.site(s).id for s in TARGET_SITES])
        """Model ids of ``TARGET_SITES``, in that order."""
        self.hand_qps = hand_qp_layouts(self.model, config)
        """Per hand (left, right), the direct QP's dofs, tracked rows, weights and limits."""
        if config.backend not in ("direct", "mink"):
            raise ValueError(f"IKConfig.backend {config.backend!r} unknown: use 'direct' or 'mink'")
        if config.backend == "direct":
            self._init_direct()
        self.reset()

    def reset(self, q: np.ndarray | None = None) -> None:
        """Start from ``q`` (54,) or the config's start posture."""
        self.configuration.update(self._start if q is None else np.asarray(q, dtype=np.float64))
        self._kinematics_stale = False

    @property
    def q(self) -> np.ndarray:
        """Current IK solution (54,) in hands-only qpos order (left 27, right 27)."""
        return self.configuration.q

    def site_positions(self) -> np.ndarray:
        """World positions (12, 3) of the target sites at the current solution (TARGET_SITES order)."""
        self._refresh_kinematics()
        return self.configuration.data.site_xpos[self.site_ids].copy()

    def solve(self, targets: np.ndarray, q: np.ndarray | None = None) -> np.ndarray:
        """One control step toward ``targets`` (12, 3) from ``q`` (54,) if given; returns a^IK (46,).

        With ``q`` the solve is closed loop: linearised at (and limited around) those joint
        positions, as PianoMime's prior is at the live simulator state.
        """
        targets = np.asarray(targets, dtype=np.float64)
        if targets.shape != (NUM_TARGETS, 3) or not np.isfinite(targets).all():
            raise IKTargetError(
                f"IK targets must be finite (12, 3) (per hand: wrist, thumb..little), got {targets.shape}"
            )
        if q is not None:
            q = np.asarray(q, dtype=np.float64)
            if q.shape != (self.model.nq,) or not np.isfinite(q).all():
                raise IKTargetError(f"IK start q must be finite ({self.model.nq},), got {q.shape}")
            self.configuration.update(q)
            self._kinematics_stale = False
        cfg = self.config
        if cfg.backend == "direct":
            for _ in range(cfg.iterations):
                self._direct_step(targets)
            return self.action()
        self._sites.targets[:] = targets
        self._refresh_kinematics()
        for _ in range(cfg.iterations):
            vel = mink.solve_ik(
                self.configuration,
                self._tasks,
                cfg.dt,
                cfg.solver,
                damping=cfg.damping,
                limits=self._limits,
            )
            self.configuration.integrate_inplace(vel, cfg.dt)
        return self.action()

    def _init_direct(self) -> None:
        """Scratch buffers and per-hand constants of the direct QP."""
        cfg = self.config
        self._hand_sites = [self.site_ids[hand.site_rows] for hand in self.hand_qps]
        # Each hand's six site Jacobians written straight into the rows of one full-width buffer
        # (row blocks of a C-ordered array are contiguous), then its dofs taken in one gather.
        self._jac_rows = [np.zeros((3 * len(hand.site_rows), self.model.nv)) for hand in self.hand_qps]
        self._jac_hand = [np.empty((18, len(hand.dofs))) for hand in self.hand_qps]
        # (site id, its 3 rows of the hand's buffer) per site: views made once
        self._site_jac_rows = [
            [(int(sid), rows[3 * k : 3 * k + 3]) for k, sid in enumerate(sites)]
            for sites, rows in zip(self._hand_sites, self._jac_rows, strict=True)
        ]
        # every hand tracks rows 6h..6h+5 of TARGET_SITES: its errors are one slice of all of them
        for h, hand in enumerate(self.hand_qps):
            if not np.array_equal(hand.site_rows, np.arange(6 * h, 6 * h + 6)):
                raise ValueError(f"hand {h} must track TARGET_SITES rows {6 * h}..{6 * h + 5}")
        self._box = [np.hstack([np.eye(len(h.dofs)), -np.eye(len(h.dofs))]) for h in self.hand_qps]  # Cᵀx ≥ b
        # The constant terms of H and ∇, added in the same order as written in _direct_step's
        # docstring (so the same floats as summing them each step, for fewer array calls a step).
        self._posture_hess = [cfg.posture_cost**2 * np.eye(len(h.dofs)) for h in self.hand_qps]
        self._coupling_hess = [cfg.coupling_cost**2 * (h.coupling.T @ h.coupling) for h in self.hand_qps]
        self._rest_hand = [self._rest[h.dofs] for h in self.hand_qps]
        self._neg_weights = [-h.weights for h in self.hand_qps]  # -w·e as (-w)·e: the same floats

    def hand_jacobian(self, h: int) -> np.ndarray:
        """The Jacobian (18, n) of hand ``h``'s six sites on its dofs at the current configuration
        (``direct`` backend only; a scratch buffer the next call overwrites)."""
        data = self.configuration.data
        for sid, rows in self._site_jac_rows[h]:
            mujoco.mj_jacSite(self.model, data, rows, None, sid)
        return np.take(self._jac_rows[h], self.hand_qps[h].dofs, axis=1, out=self._jac_hand[h])

    def hand_task(self, h: int, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hand ``h``'s share of the target task at the current configuration: ``hand_jacobian(h)``
        and its sites' errors x − target (18,)."""
        data, hand = self.configuration.data, self.hand_qps[h]
        return self.hand_jacobian(h), (data.site_xpos[self._hand_sites[h]] - targets[hand.site_rows]).ravel()

    def _direct_step(self, targets: np.ndarray) -> None:
        """One QP step per hand from the current configuration (PianoMime's formulation):
        min ½‖W(JΔq − e)‖² + w_p²‖q + Δq − q_rest‖² + w_c²‖A(q + Δq)‖² + (damping + μ)‖Δq‖²,
        μ = lm_damping·‖W e‖², subject to −g·(q − q_min) ≤ Δq ≤ g·(q_max − q)."""
        cfg = self.config
        self._refresh_kinematics()
        data = self.configuration.data
        q = data.qpos.copy()
        errors = (data.site_xpos[self.site_ids] - targets).ravel()  # both hands' x − target at once
        for h, hand in enumerate(self.hand_qps):
            dofs, n = hand.dofs, len(hand.dofs)
            jac, err = self.hand_jacobian(h), errors[18 * h : 18 * h + 18]
            wj = hand.weights[:, None] * jac
            we = self._neg_weights[h] * err  # −W e, gain 1
            hess = wj.T @ wj
            grad = -(we @ wj)
            mu = cfg.lm_damping * float(we @ we)
            qh = q[dofs]
            if cfg.posture_cost > 0:
                hess += self._posture_hess[h]
                grad += cfg.posture_cost**2 * (qh - self._rest_hand[h])
            if cfg.coupling_cost > 0:
                a = hand.coupling
                hess += self._coupling_hess[h]
                grad += cfg.coupling_cost**2 * ((a @ qh) @ a)
            hess.reshape(-1)[:: n + 1] += cfg.damping + mu  # the diagonal, in place
            lower, upper = hand.step_box(qh, cfg.limit_gain)
            dq = quadprog.solve_qp(hess, -grad, self._box[h], np.concatenate([lower, -upper]), 0)[0]
            q[dofs] = qh + dq
        # The kinematics of the new q are computed when next read (a closed-loop solve replaces q
        # with the simulator's before that, so its step needs none).
        self.configuration.data.qpos[:] = q
        self._kinematics_stale = True

    def _refresh_kinematics(self) -> None:
        """Bring the configuration's frames and Jacobians to its q if a direct step left them behind."""
        if self._kinematics_stale:
            self.configuration.update()
            self._kinematics_stale = False

    def action(self) -> np.ndarray:
        """a^IK (46,): actuator targets of the current solution, clipped to the ctrl ranges."""
        # np.minimum/np.maximum: np.clip's values, fewer calls inside numpy
        ctrl = self._q2ctrl @ self.configuration.data.qpos
        return np.minimum(np.maximum(ctrl, self._ctrl_lo), self._ctrl_hi)


def split_action(action46: np.ndarray, side: Side) -> np.ndarray:
    """One hand's 23 actuator targets out of a (…, 46) action (left first)."""
    i = SIDES.index(side)
    return np.asarray(action46)[..., i * NUM_ACTUATORS_PER_HAND : (i + 1) * NUM_ACTUATORS_PER_HAND]
