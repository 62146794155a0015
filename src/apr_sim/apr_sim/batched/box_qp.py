"""Batched box-constrained QP: min ½ xᵀHx + gᵀx  s.t.  lo ≤ x ≤ hi, for a batch of small SPD H.

The IK prior's QP (``apr_sim.world.ik``) has only box constraints, so its KKT conditions are

    Hx + g = μ,   μ_i ≥ 0 where x_i = lo_i,   μ_i ≤ 0 where x_i = hi_i,   μ_i = 0 in between.

``solve_box_qp`` is the primal active-set method (Nocedal & Wright, *Numerical Optimization*,
Alg. 16.3) for every problem of the batch at once: a working set of bounds held fixed, the
equality-constrained minimiser on the rest (one batched Cholesky of H with the fixed rows and
columns replaced by the identity), then either a step to it, stopped at the first bound it
crosses (that bound joins the set), or, at the minimiser, the bound with the most wrongly signed
multiplier leaves the set. The objective falls at every step, so for SPD H (the prior adds
damping) it ends at the unique minimiser, quadprog's answer up to the round-off of the
factorisation, in float64 here: the prior's H has a condition number near 1e14, where float32
keeps no digit of its null-space directions. It starts from the unconstrained minimiser clipped
into the box, with the clipped bounds as its working set.

(The primal-dual active-set method, one Newton step on all the sets at once, cycles on these
problems: their H is far from an M-matrix.)

Why not mink-warp's solver: it solves the same problem by ADMM in Warp's float32 kernels, which a
condition number of 1e14 defeats (issue 23's evaluation, docs/training.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class BoxQPResult:
    """Minimisers (B, n), multipliers μ = Hx + g on the bounds held (0 elsewhere) (B, n), the
    factorisations used, and a (B,) mask of the problems that reached their KKT point."""

    x: torch.Tensor
    multipliers: torch.Tensor
    iterations: int
    converged: torch.Tensor


def _one_hot(index: torch.Tensor, n: int) -> torch.Tensor:
    """(B,) indices -> (B, n) bool rows with one True each."""
    return torch.arange(n, device=index.device) == index.unsqueeze(-1)


def _solve_on_free_set(
    hess: torch.Tensor, grad: torch.Tensor, x_bound: torch.Tensor, at_bound: torch.Tensor
) -> torch.Tensor:
    """x with x_A = x_bound_A on the bound set A and H_FF x_F = −(g_F + H_FA x_A) on the rest."""
    free = ~at_bound
    fixed = torch.where(at_bound, x_bound, torch.zeros_like(x_bound))
    rhs = torch.where(free, -(grad + (hess @ fixed.unsqueeze(-1)).squeeze(-1)), fixed)
    keep = free.unsqueeze(-1) & free.unsqueeze(-2)
    reduced = torch.where(keep, hess, torch.zeros_like(hess))
    reduced = reduced + torch.diag_embed(at_bound.to(hess.dtype))
    chol, _ = torch.linalg.cholesky_ex(reduced)
    return torch.cholesky_solve(rhs.unsqueeze(-1), chol).squeeze(-1)


def solve_box_qp(
    hess: torch.Tensor,
    grad: torch.Tensor,
    lo: torch.Tensor,
    hi: torch.Tensor,
    max_iterations: int = 200,
    check_every: int = 4,
) -> BoxQPResult:
    """Minimise ½ xᵀHx + gᵀx over lo ≤ x ≤ hi for each problem of the batch (module docstring).

    ``hess`` (B, n, n) SPD, ``grad``/``lo``/``hi`` (B, n) with lo ≤ hi (±inf for an unbounded
    side). Stops when every problem is at its KKT point or after ``max_iterations``
    factorisations (``converged`` False for the problems still moving; their x is feasible and
    no worse than where they started). ``check_every``: the loop asks whether every problem is
    done (a device-to-host sync on a GPU) every that many factorisations only.
    """
    if hess.ndim != 3 or hess.shape[-1] != hess.shape[-2] or grad.shape != hess.shape[:-1]:
        raise ValueError(
            f"hess must be (B, n, n) and grad (B, n), got {tuple(hess.shape)}, {tuple(grad.shape)}"
        )
    if lo.shape != grad.shape or hi.shape != grad.shape:
        raise ValueError(f"lo and hi must be {tuple(grad.shape)}, got {tuple(lo.shape)}, {tuple(hi.shape)}")
    if torch.any(lo > hi):
        raise ValueError("every lo must be <= hi")
    none = torch.zeros_like(lo, dtype=torch.bool)
    x_free = _solve_on_free_set(hess, grad, lo, none)
    at_lo, at_hi = x_free <= lo, (x_free >= hi) & ~(x_free <= lo)
    x = torch.clamp(x_free, lo, hi)
    # Multipliers this far below zero (in the gradient's own units) are round-off, not a reason to
    # release a bound: that would cycle on ties.
    tol = 1e-10 * (grad.abs().amax(-1, keepdim=True) + 1.0)
    done = ~torch.any(at_lo | at_hi, dim=-1)  # the unconstrained minimiser is inside the box
    mu = torch.zeros_like(x)
    iterations = 1
    while iterations < max_iterations and not ((iterations - 1) % check_every == 0 and bool(done.all())):
        held = at_lo | at_hi
        target = _solve_on_free_set(hess, grad, torch.where(at_lo, lo, hi), held)
        iterations += 1
        step = target - x
        # The longest step along `step` that stays in the box, and the bound that stops it.
        to_lo = torch.where(~held & (step < 0), (lo - x) / step, torch.full_like(x, torch.inf))
        to_hi = torch.where(~held & (step > 0), (hi - x) / step, torch.full_like(x, torch.inf))
        ratio = torch.minimum(to_lo, to_hi)
        alpha, blocker = ratio.min(-1)
        full = alpha >= 1.0
        grad_at = (hess @ target.unsqueeze(-1)).squeeze(-1) + grad
        wrong = torch.where(at_lo, -grad_at, torch.where(at_hi, grad_at, torch.zeros_like(grad_at)))
        worst, release = wrong.max(-1)
        optimal = full & (worst <= tol.squeeze(-1))
        moving = ~done
        # Full step: move to the minimiser; release the worst bound unless it is optimal.
        go_full = moving & full
        x = torch.where(go_full.unsqueeze(-1), target, x)
        mu = torch.where((go_full & optimal).unsqueeze(-1), torch.where(held, grad_at, 0.0), mu)
        # (Masks, not index lists: no device-to-host sync inside the loop.)
        n = x.shape[-1]
        drop = (go_full & ~optimal).unsqueeze(-1) & _one_hot(release, n)
        at_lo, at_hi = at_lo & ~drop, at_hi & ~drop
        # Blocked step: go as far as the box allows; the blocking bound joins the working set.
        block = moving & ~full
        x_blocked = torch.clamp(x + alpha.clamp(max=1.0).unsqueeze(-1) * step, lo, hi)
        x = torch.where(block.unsqueeze(-1), x_blocked, x)
        joins = block.unsqueeze(-1) & _one_hot(blocker, n)
        goes_low = (torch.gather(step, -1, blocker.unsqueeze(-1)) < 0).expand_as(joins)
        at_lo, at_hi = at_lo | (joins & goes_low), at_hi | (joins & ~goes_low)
        x = torch.where(joins, torch.where(goes_low, lo, hi), x)
        done = done | (moving & optimal)
    return BoxQPResult(x, mu, iterations, done)
