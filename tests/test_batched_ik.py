"""The batched IK prior's pieces against their CPU references: the box QP against quadprog, site
Jacobians against mj_jacSite, and BatchedIKPrior against IKPrior on real song targets."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import quadprog
import torch
from apr_sim.batched.batched_ik import BatchedIKPrior, mujoco_kinematics
from apr_sim.batched.box_qp import solve_box_qp
from apr_sim.batched.site_jacobian import SiteJacobianLayout, site_jacobians
from apr_sim.env.piano_env import PianoEnv
from apr_sim.world.forearm import ik_hands_model
from apr_sim.world.ik import TARGET_SITES, IKConfig, IKPrior


def _objective(h: np.ndarray, g: np.ndarray, x: np.ndarray) -> float:
    return float(0.5 * x @ h @ x + g @ x)


def test_box_qp_matches_quadprog_and_kkt_holds():
    """Random SPD problems with a mix of active lower/upper/free bounds and some infinite sides."""
    rng = np.random.default_rng(0)
    b, n = 64, 12
    a = rng.normal(size=(b, n, n))
    h = a @ a.transpose(0, 2, 1) + 1e-3 * np.eye(n)
    g = rng.normal(size=(b, n)) * 3
    lo, hi = -rng.uniform(0.05, 1.0, (b, n)), rng.uniform(0.05, 1.0, (b, n))
    lo[:, 0] = -np.inf
    res = solve_box_qp(*(torch.as_tensor(x) for x in (h, g, lo, hi)))
    assert bool(res.converged.all())
    x, mu = res.x.numpy(), res.multipliers.numpy()
    n_active = 0
    for i in range(b):
        lo_q = np.where(np.isfinite(lo[i]), lo[i], -1e16)
        ref = quadprog.solve_qp(
            h[i], -g[i], np.hstack([np.eye(n), -np.eye(n)]), np.concatenate([lo_q, -hi[i]])
        )[0]
        # tol[any-x86]: float64 solve, cond(H) ≤ ~5e4 (the +1e-3 I): error ≲ 1e-11 ≪ 1e-9
        np.testing.assert_allclose(x[i], ref, atol=1e-9)
        # tol[any-x86]: float64 objective, O(10) values: round-off ~1e-14 ≪ 1e-10
        assert _objective(h[i], g[i], x[i]) <= _objective(h[i], g[i], ref) + 1e-10
        # tol[any-x86]: active bounds are set exactly (x = lo/hi); 1e-12 only absorbs the clip
        n_active += int(np.sum((x[i] <= lo[i] + 1e-12) | (x[i] >= hi[i] - 1e-12)))
    assert n_active > b  # the bounds did bind
    # KKT: feasible, μ = Hx + g, sign conditions on the active sets, 0 in between.
    # tol[any-x86]: feasibility: the solver clips to the bounds exactly
    assert np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12)
    # tol[any-x86]: float64 KKT residual ~1e-13 ≪ 1e-8
    np.testing.assert_allclose(np.einsum("bij,bj->bi", h, x) + g, mu, atol=1e-8)
    free = (x > lo + 1e-9) & (x < hi - 1e-9)
    assert np.all(np.abs(mu[free]) < 1e-8)  # tol[any-x86]: float64 KKT residual ~1e-13 ≪ 1e-8
    # tol[any-x86]: float64 KKT signs with 1e-9 slack ≫ round-off
    assert np.all(mu[x <= lo + 1e-12] >= -1e-9) and np.all(mu[x >= hi - 1e-12] <= 1e-9)


def test_box_qp_unconstrained_optimum_inside_box_is_the_newton_step():
    h = torch.tensor([[[2.0, 0.5], [0.5, 1.0]]], dtype=torch.float64)
    g = torch.tensor([[-1.0, -0.5]], dtype=torch.float64)
    res = solve_box_qp(
        h, g, torch.full((1, 2), -10.0, dtype=torch.float64), torch.full((1, 2), 10.0, dtype=torch.float64)
    )
    # tol[any-x86]: float64 2x2 solve, assert_close default rtol 1e-7 ≫ round-off
    torch.testing.assert_close(res.x, torch.linalg.solve(h, -g.unsqueeze(-1)).squeeze(-1))
    assert res.iterations == 1


def test_box_qp_rejects_bad_shapes_and_empty_boxes():
    h, g = torch.eye(3)[None].double(), torch.zeros(1, 3).double()
    with pytest.raises(ValueError, match="lo must be <= hi"):
        solve_box_qp(h, g, torch.ones(1, 3).double(), torch.zeros(1, 3).double())
    with pytest.raises(ValueError, match=r"\(B, n, n\)"):
        solve_box_qp(torch.eye(3).double(), g, g, g)


def test_site_jacobians_equal_mj_jacsite():
    model = ik_hands_model()
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    lo, hi = model.jnt_range.T
    data.qpos[:] = rng.uniform(lo, hi)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    ids = np.array([model.site(s).id for s in TARGET_SITES])
    layout = SiteJacobianLayout.of(model, ids)
    t = lambda x: torch.as_tensor(x)[None]  # noqa: E731
    jac = site_jacobians(t(data.site_xpos[ids]), t(data.xanchor), t(data.xaxis),
                         torch.as_tensor(layout.moves), torch.as_tensor(layout.is_hinge))[0]  # fmt: skip
    ref = np.zeros((3, model.nv))
    for s, sid in enumerate(ids):
        mujoco.mj_jacSite(model, data, ref, None, int(sid))
        # tol[any-x86]: float64 cross products of O(1) vectors: ~1e-16 ≪ 1e-12
        np.testing.assert_allclose(jac[s].numpy(), ref, atol=1e-12)


@pytest.fixture(scope="module")
def stan_env():
    return PianoEnv("twinkle")


def test_batched_ik_meets_the_cpu_priors_targets_on_a_song(stan_env):
    """Closed loop on the prior's own trajectory: each world starts where IKPrior stands, both solve
    one step toward the song's targets; the fingertips land where quadprog's do (the task space),
    the objective is the same, and the actions agree up to the QP's flat null space."""
    env = stan_env
    model = ik_hands_model()
    cpu = IKPrior(IKConfig(), model=model)
    batched = BatchedIKPrior(model, mujoco_kinematics(model), IKConfig())
    cpu.reset(env.start_pose())
    qs, targets = [], []
    for t in range(0, 60):
        qs.append(cpu.q.copy())
        targets.append(env._ik_target(t))
        cpu.solve(env._ik_target(t))
    q0, tg = np.stack(qs), np.stack(targets)
    ref_q, ref_a = [], []
    for q, tgt in zip(q0, tg, strict=True):
        ref_a.append(cpu.solve(tgt, q))
        ref_q.append(cpu.q.copy())
    q_new, a_new = batched.solve(torch.as_tensor(tg), torch.as_tensor(q0))
    assert bool(batched.last_converged.all())
    kin = mujoco_kinematics(model)
    tips_b = kin(q_new)[0].numpy()
    tips_c = kin(torch.as_tensor(np.stack(ref_q)))[0].numpy()
    fingertips = [i for i, s in enumerate(TARGET_SITES) if "wrist" not in s]
    # tol[any-x86]: task space is well conditioned (W = 1e4): 20 µm ≫ solver round-off there
    np.testing.assert_allclose(tips_b[:, fingertips], tips_c[:, fingertips], atol=2e-5)
    # The joints: equal up to the null space (a few mrad at most), the actions likewise.
    # tol[same-machine]: null space of cond(H)~1e14 QP is set by round-off; bound measured here
    assert np.max(np.abs(q_new.numpy() - np.stack(ref_q))) < 5e-3
    # tol[same-machine]: null space of cond(H)~1e14 QP is set by round-off; bound measured here
    assert np.max(np.abs(a_new.numpy() - np.stack(ref_a))) < 1e-2
