"""PianoMime's IK prior for B worlds at once: the per-hand QP of ``apr_sim.world.ik`` in torch.

Per world and hand (27 dofs, 6 sites), from the configuration q of that world:

    min_Δq ½‖W(JΔq − e)‖² + w_p²‖q + Δq − q_rest‖² + w_c²‖A(q + Δq)‖² + (damping + μ)‖Δq‖²
    s.t.   −g·(q − q_min) ≤ Δq ≤ g·(q_max − q),        μ = lm_damping·‖W e‖²

exactly ``IKPrior._direct_step`` (the ``direct`` backend, PianoMime's formulation), with all 2B
problems solved by one batched active-set QP (``box_qp``) in float64. The kinematics (site
positions, joint anchors and axes at q) come from a callable, so the same code runs on MuJoCo Warp
(``warp_env``) and, in the tests, on C MuJoCo.

Where it may differ from the CPU prior: W = 1e4 makes H's condition number ~1e14, so the
directions W·J barely sees (the null space of the fingertip task) are set by round-off in any
factorisation; quadprog and this solver agree on the tracked fingertips and on the objective, not
digit for digit on Δq (``tests/test_batched_ik.py``).
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np
import torch

from apr_sim.batched.box_qp import solve_box_qp
from apr_sim.batched.site_jacobian import SiteJacobianLayout, site_jacobians
from apr_sim.world.ik import (
    TARGET_SITES,
    UNBOUNDED_STEP,
    IKConfig,
    hand_qp_layouts,
    joint_to_actuator_matrix,
    rest_qpos,
)

Kinematics = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]
"""q (B, nq) -> (site positions of TARGET_SITES (B, 12, 3), joint anchors (B, njnt, 3), axes)."""


class BatchedIKPrior:
    """a^IK for B worlds: ``solve(targets, q)`` (module docstring). Tensors on ``device``, float64."""

    def __init__(
        self,
        model: mujoco.MjModel,
        kinematics: Kinematics,
        config: IKConfig | None = None,
        device: torch.device | str = "cpu",
    ):
        config = IKConfig() if config is None else config
        if config.backend != "direct":
            raise ValueError("the batched IK prior implements the 'direct' backend (PianoMime's per-hand QP)")
        self.config, self.kinematics = config, kinematics
        self.device = torch.device(device)
        f64 = dict(dtype=torch.float64, device=self.device)
        site_ids = np.array([model.site(s).id for s in TARGET_SITES])
        layout = SiteJacobianLayout.of(model, site_ids)
        self._moves = torch.as_tensor(layout.moves, device=self.device)
        self._is_hinge = torch.as_tensor(layout.is_hinge, device=self.device)
        hands = hand_qp_layouts(model, config)  # the CPU prior's own per-hand split

        def stacked(field: str, **kw) -> torch.Tensor:
            return torch.as_tensor(np.stack([getattr(h, field) for h in hands]), **kw)

        self._dofs = stacked("dofs", device=self.device)  # (2, n)
        self._w = stacked("weights", **f64)  # (2, 18): per hand, 6 sites × xyz
        self._coupling = stacked("coupling", **f64)  # (2, 4, n)
        self._lo, self._hi = stacked("lo", **f64), stacked("hi", **f64)
        self._limited = stacked("limited", device=self.device)
        self._rest = torch.as_tensor(rest_qpos(model), **f64)
        self._q2ctrl = torch.as_tensor(joint_to_actuator_matrix(model), **f64)
        self._ctrl_lo = torch.as_tensor(model.actuator_ctrlrange[:, 0], **f64)
        self._ctrl_hi = torch.as_tensor(model.actuator_ctrlrange[:, 1], **f64)
        self.last_converged: torch.Tensor | None = None
        self.last_iterations = 0

    def solve(self, targets: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """From q (B, nq) toward ``targets`` (B, 12, 3): (new q (B, nq), a^IK (B, nu)), as
        ``IKPrior.solve(targets, q)`` of each world (closed loop)."""
        q = q.to(torch.float64)
        for _ in range(self.config.iterations):
            q = self._step(targets.to(torch.float64), q)
        return q, self.action(q)

    def action(self, q: torch.Tensor) -> torch.Tensor:
        """a^IK (B, nu): actuator targets of joint positions q, clipped to the ctrl ranges."""
        return torch.clamp(q @ self._q2ctrl.T, self._ctrl_lo, self._ctrl_hi)

    def _step(self, targets: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        cfg, b = self.config, q.shape[0]
        sites, anchors, axes = self.kinematics(q)
        jac = site_jacobians(sites, anchors, axes, self._moves, self._is_hinge)  # (B, 12, 3, nv)
        jac = jac.reshape(b, 2, 18, -1)
        dofs = self._dofs
        jac_h = torch.stack([jac[:, h][:, :, dofs[h]] for h in range(2)], dim=1)  # (B, 2, 18, n)
        err = (sites - targets).reshape(b, 2, 18)
        wj = self._w[None, :, :, None] * jac_h
        we = -self._w[None] * err
        hess = wj.transpose(-1, -2) @ wj
        grad = -(we.unsqueeze(-2) @ wj).squeeze(-2)
        mu = cfg.lm_damping * (we * we).sum(-1)  # (B, 2)
        qh = torch.stack([q[:, dofs[h]] for h in range(2)], dim=1)  # (B, 2, n)
        n = qh.shape[-1]
        eye = torch.eye(n, dtype=q.dtype, device=q.device)
        if cfg.posture_cost > 0:
            rest = torch.stack([self._rest[dofs[h]] for h in range(2)])
            hess = hess + cfg.posture_cost**2 * eye
            grad = grad + cfg.posture_cost**2 * (qh - rest)
        if cfg.coupling_cost > 0:
            a = self._coupling
            hess = hess + cfg.coupling_cost**2 * (a.transpose(-1, -2) @ a)
            grad = grad + cfg.coupling_cost**2 * (
                (a @ qh.unsqueeze(-1)).squeeze(-1).unsqueeze(-2) @ a
            ).squeeze(-2)
        hess = hess + (cfg.damping + mu)[..., None, None] * eye
        g = cfg.limit_gain
        lower = torch.where(self._limited, -g * (qh - self._lo), torch.full_like(qh, -UNBOUNDED_STEP))
        upper = torch.where(self._limited, g * (self._hi - qh), torch.full_like(qh, UNBOUNDED_STEP))
        lower = torch.minimum(lower, upper)  # a joint a hair past its limit: the box stays non-empty
        res = solve_box_qp(hess.reshape(2 * b, n, n), grad.reshape(2 * b, n), lower.reshape(2 * b, n),
                           upper.reshape(2 * b, n))  # fmt: skip
        self.last_converged = res.converged.reshape(b, 2)
        self.last_iterations = res.iterations
        dq = res.x.reshape(b, 2, n)
        out = q.clone()
        for h in range(2):
            out[:, dofs[h]] = qh[:, h] + dq[:, h]
        return out


def mujoco_kinematics(model: mujoco.MjModel) -> Kinematics:
    """A ``Kinematics`` on C MuJoCo, world by world (reference and tests; the env uses Warp's)."""
    data = mujoco.MjData(model)
    site_ids = np.array([model.site(s).id for s in TARGET_SITES])

    def kinematics(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        qn = q.detach().cpu().numpy()
        sites, anchors, axes = [], [], []
        for row in qn:
            data.qpos[:] = row
            mujoco.mj_kinematics(model, data)
            sites.append(data.site_xpos[site_ids].copy())
            anchors.append(data.xanchor.copy())
            axes.append(data.xaxis.copy())
        out = (
            torch.as_tensor(np.stack(x), dtype=torch.float64, device=q.device) for x in (sites, anchors, axes)
        )
        return tuple(out)

    return kinematics
