"""IK prior: mink QP inverse kinematics from fingertip/wrist targets to the 46 actuator targets a^IK.

The prior runs on the hands-only model (``hand_model.hands_model()``, nv = 54, no piano keys: 3-6x
faster than solving on the scene). It keeps its *own* kinematic configuration, warm-started from
its previous solution, and never reads the simulator's state: position actuators need the desired
joint positions, and a prior that is a pure function of the target trajectory is deterministic
and can be cached per song.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import mink
import mujoco
import numpy as np

from apr_sim.hand_model import hands_model
from apr_sim.hand_spec import (
    FINGERTIP_SITES,
    NUM_ACTUATORS_PER_HAND,
    NUM_ARM_JOINTS,
    NUM_HAND_ACTUATORS,
    PREFIX,
    SIDES,
    WRIST_SITE,
    Side,
)

NUM_TARGETS: Final[int] = 12  # 10 fingertips + 2 wrists
# Target row order used everywhere (IK, demonstrator trajectories): per hand (left, right),
# the wrist first, then thumb..little (PianoMime's column order).
TARGET_SITES: Final[tuple[str, ...]] = tuple(
    PREFIX[s] + n for s in SIDES for n in (WRIST_SITE, *FINGERTIP_SITES)
)

# A relaxed pianist posture (rad) the posture task pulls toward: fingers gently curled, thumb
# slightly opposed. Unlisted joints rest at 0.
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
    """Weights and solver settings of the IK prior."""

    fingertip_cost: float = 1.0
    """Position cost of each fingertip target (per metre)."""
    wrist_cost: float = 0.2
    """Position cost of each wrist target: wrists guide, fingertips decide."""
    posture_cost: float = 0.02
    """Cost pulling every joint toward REST_POSTURE (regularises the redundant hand)."""
    coupling_cost: float = 0.3
    """Cost of q_J1 - q_J2 on the tendon-coupled long fingers (the sim splits J0 roughly evenly)."""
    iterations: int = 2
    """QP solves per control step (warm-started from the previous step's solution)."""
    dt: float = 0.05
    """Integration step of the differential IK (the control period)."""
    damping: float = 1e-4
    """Levenberg-Marquardt damping on all DoFs."""
    solver: str = "quadprog"
    """qpsolvers backend ('quadprog' or 'daqp'; quadprog measured ~2x faster on this 54-DoF QP)."""


class SitePositionTask(mink.Task):
    """Position-only tracking of several sites in one task: error = p_site - p_target (3 rows a site).

    Equivalent to one mink FrameTask per site with zero orientation cost, without building an SE3
    and a 6-row Jacobian per site (the IK runs every control step).
    """

    def __init__(self, model: mujoco.MjModel, sites: tuple[str, ...], costs: np.ndarray):
        super().__init__(cost=np.repeat(np.asarray(costs, dtype=np.float64), 3), gain=1.0)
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


class IKPrior:
    """Tracks 12 world-frame targets (per hand: wrist, thumb..little) and returns a^IK (46,)."""

    def __init__(self, config: IKConfig = IKConfig(), model: mujoco.MjModel | None = None):
        self.config = config
        self.model = hands_model() if model is None else model
        if self.model.nu != NUM_HAND_ACTUATORS or self.model.nq != 2 * NUM_ARM_JOINTS:
            raise ValueError(
                f"IKPrior needs the two-hand hands-only model (nq=54, nu=46), got nq={self.model.nq}"
            )
        self.configuration = mink.Configuration(self.model)
        self._rest = rest_qpos(self.model)
        costs = [config.wrist_cost if s.endswith(WRIST_SITE) else config.fingertip_cost for s in TARGET_SITES]
        self._sites = SitePositionTask(self.model, TARGET_SITES, np.array(costs))
        self._posture = mink.PostureTask(self.model, cost=config.posture_cost)
        self._posture.set_target(self._rest)
        pairs = [
            (PREFIX[s] + f"{f}J1", PREFIX[s] + f"{f}J2") for s in SIDES for f in ("FF", "MF", "RF", "LF")
        ]
        self._coupling = JointCouplingTask(self.model, pairs, config.coupling_cost)
        self._tasks = [self._sites, self._posture, self._coupling]
        self._limits = [mink.ConfigurationLimit(self.model)]
        self._q2ctrl = joint_to_actuator_matrix(self.model)
        self._ctrl_lo = self.model.actuator_ctrlrange[:, 0].copy()
        self._ctrl_hi = self.model.actuator_ctrlrange[:, 1].copy()
        self._site_ids = np.array([self.model.site(s).id for s in TARGET_SITES])
        self.reset()

    def reset(self, q: np.ndarray | None = None) -> None:
        """Start from ``q`` (54,) or the rest posture."""
        self.configuration.update(self._rest if q is None else np.asarray(q, dtype=np.float64))

    @property
    def q(self) -> np.ndarray:
        """Current IK solution (54,) in hands-only qpos order (left 27, right 27)."""
        return self.configuration.q

    def site_positions(self) -> np.ndarray:
        """World positions (12, 3) of the target sites at the current solution (TARGET_SITES order)."""
        return self.configuration.data.site_xpos[self._site_ids].copy()

    def solve(self, targets: np.ndarray) -> np.ndarray:
        """One control step: move toward ``targets`` (12, 3) and return a^IK (46,) in action order."""
        targets = np.asarray(targets, dtype=np.float64)
        if targets.shape != (NUM_TARGETS, 3) or not np.all(np.isfinite(targets)):
            raise IKTargetError(
                f"IK targets must be finite (12, 3) (per hand: wrist, thumb..little), got {targets.shape}"
            )
        self._sites.targets[:] = targets
        cfg = self.config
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

    def action(self) -> np.ndarray:
        """a^IK (46,): actuator targets of the current solution, clipped to the ctrl ranges."""
        return np.clip(self._q2ctrl @ self.configuration.q, self._ctrl_lo, self._ctrl_hi)


def split_action(action46: np.ndarray, side: Side) -> np.ndarray:
    """One hand's 23 actuator targets out of a (…, 46) action (left first)."""
    i = SIDES.index(side)
    return np.asarray(action46)[..., i * NUM_ACTUATORS_PER_HAND : (i + 1) * NUM_ACTUATORS_PER_HAND]
