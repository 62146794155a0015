"""Benchmark: the batched IK prior's QP solvers against quadprog on PianoMime's problems.

Issue 23 asks to evaluate mink-warp before writing a batched box-constrained solver. Same
problems for every solver: the IK prior's own Stan_1 states (open loop, ``--steps`` of them, each a
world), one QP step toward that step's targets. Rows:

* ``quadprog`` (``IKPrior``, the CPU prior, float64): the reference;
* ``box_qp float64`` (``BatchedIKPrior``, what ``WarpPianoEnv`` runs);
* ``box_qp float32``: the same solver with the QP in float32 (Warp's precision);
* ``mink-warp ConstrainedSolver`` (ADMM, float32, Warp kernels): one FrameTask per target site
  with the prior's costs and lm_damping, ``ConfigurationLimit(gain=1)``, damping 1e-6; only if
  ``mink_warp`` imports (it is not a dependency: ``pip install --no-deps mink-warp==0.1.0``).

Per row: the largest distance of a fingertip after the step from where quadprog's step puts it,
the largest distance to the target (quadprog's is the floor), and the largest amount by which the
QP objective exceeds quadprog's (absolute; quadprog's own range is printed beside it).
Usage: ``python bench/ik_solvers.py [--steps 64] [--admm-iters 30]``
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import apr_sim.batched.batched_ik as bik
import numpy as np
import torch
from apr_sim.batched.batched_ik import BatchedIKPrior, mujoco_kinematics
from apr_sim.batched.box_qp import solve_box_qp
from apr_sim.env.piano_env import PianoEnv
from apr_sim.world.forearm import ik_hands_model
from apr_sim.world.ik import TARGET_SITES, IKConfig, IKPrior

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SONGS = REPO.parent / "shared" / "data" / "pianomime"
FINGERTIPS = [i for i, s in enumerate(TARGET_SITES) if "wrist" not in s]


def problems(song: str, songs_dir: str | None, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(q (B, 54), targets (B, 12, 3)): the open-loop prior's states along the song."""
    env = PianoEnv(song, songs_dir=songs_dir)
    ik = IKPrior(IKConfig(), model=ik_hands_model())
    ik.reset(env.start_pose())
    qs, targets = [], []
    for t in range(min(steps, env.num_steps)):
        qs.append(ik.q.copy())
        targets.append(env._ik_target(t))
        ik.solve(env._ik_target(t))
    return np.stack(qs), np.stack(targets)


def objective(ik: IKPrior, q0: np.ndarray, q1: np.ndarray, targets: np.ndarray) -> float:
    """½‖W(JΔq − e)‖² + (damping + μ)‖Δq‖² of the step q0 -> q1 (both hands), at q0."""
    ik.reset(q0)
    cfg, total = ik.config, 0.0
    for h, hand in enumerate(ik.hand_qps):
        jac, err = ik.hand_task(h, targets)
        w, dq = hand.weights, (q1 - q0)[hand.dofs]
        mu = cfg.lm_damping * float((w * err) @ (w * err))
        total += 0.5 * float(np.sum((w * (jac @ dq + err)) ** 2)) + 0.5 * (cfg.damping + mu) * float(dq @ dq)
    return total


def mink_warp_step(model, q0: np.ndarray, targets: np.ndarray, admm_iters: int) -> np.ndarray | None:
    try:
        import mink_warp as mw
        import warp as wp
    except ImportError:
        return None
    cfg = IKConfig()
    b = len(q0)
    conf = mw.Configuration(model, nworld=b, device="cpu")
    conf.update(wp.array(q0.astype(np.float32), device="cpu"))
    tasks = []
    for i, site in enumerate(TARGET_SITES):
        cost = cfg.wrist_cost if "wrist" in site else (cfg.fingertip_cost,) * 3
        task = mw.FrameTask(site, "site", position_cost=cost, orientation_cost=0.0, lm_damping=cfg.lm_damping)
        pose = np.zeros((b, 7), dtype=np.float32)
        pose[:, 0] = 1.0
        pose[:, 4:] = targets[:, i]
        task.set_target(wp.array(pose, device="cpu"), configuration=conf)
        tasks.append(task)
    solver = mw.ConstrainedSolver(
        conf,
        limits=[mw.ConfigurationLimit(model, gain=cfg.limit_gain)],
        admm_iters=admm_iters,
        damping=cfg.damping,
    )
    v = solver.solve(tasks, cfg.dt)
    return q0 + v.numpy().astype(np.float64) * cfg.dt


def _float32_box_qp(h, g, lo, hi, **kw):
    """``solve_box_qp`` with the problem cast to float32 (the answer cast back)."""
    res = solve_box_qp(h.float(), g.float(), lo.float(), hi.float(), **kw)
    return type(res)(res.x.double(), res.multipliers.double(), res.iterations, res.converged)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--song", default="stan")
    parser.add_argument("--songs-dir", default=str(DEFAULT_SONGS) if DEFAULT_SONGS.is_dir() else None)
    parser.add_argument("--steps", type=int, default=64)
    parser.add_argument("--admm-iters", type=int, default=30)
    parser.add_argument("--no-mink-warp", action="store_true", help="skip the mink-warp row")
    args = parser.parse_args(argv)
    model = ik_hands_model()
    q0, targets = problems(args.song, args.songs_dir, args.steps)
    ref_ik = IKPrior(IKConfig(), model=model)
    ref = []
    for q, tgt in zip(q0, targets, strict=True):
        ref_ik.solve(tgt, q)
        ref.append(ref_ik.q.copy())
    ref = np.stack(ref)
    kin = mujoco_kinematics(model)
    tips = lambda q: kin(torch.as_tensor(q))[0].numpy()[:, FINGERTIPS]  # noqa: E731
    ref_tips = tips(ref)
    floor = np.linalg.norm(ref_tips - targets[:, FINGERTIPS], axis=-1).max()
    ref_obj = np.array([objective(ref_ik, a, b, t) for a, b, t in zip(q0, ref, targets, strict=True)])
    rows = []
    for name, dtype in (("box_qp float64", torch.float64), ("box_qp float32", torch.float32)):
        prior = BatchedIKPrior(model, kin, IKConfig())
        t0 = time.perf_counter()
        if dtype == torch.float64:
            q1, _ = prior.solve(torch.as_tensor(targets), torch.as_tensor(q0))
        else:  # the QP itself in float32: H, g and the box cast down
            bik.solve_box_qp = _float32_box_qp
            try:
                q1, _ = prior.solve(torch.as_tensor(targets), torch.as_tensor(q0))
            finally:
                bik.solve_box_qp = solve_box_qp
        note = (
            f"converged {bool(prior.last_converged.all())}, {prior.last_iterations} factorisations, "
            f"joints vs quadprog's max {np.nanmax(np.abs(q1.numpy() - ref)):.4f} rad"
        )
        rows.append((name, q1.numpy(), time.perf_counter() - t0, note))
    t0 = time.perf_counter()
    mw = None if args.no_mink_warp else mink_warp_step(model, q0, targets, args.admm_iters)
    if mw is not None:
        rows.append(
            (f"mink-warp ConstrainedSolver ({args.admm_iters} ADMM iters)", mw, time.perf_counter() - t0, "")
        )
    else:
        print("  mink-warp: not installed (pip install --no-deps mink-warp==0.1.0 to include it)")
    print(
        f"  {len(q0)} PianoMime QP steps of {args.song}; quadprog's fingertips are "
        f"{1e3 * floor:.3f} mm from their targets at most; its objective spans "
        f"{ref_obj.min():.2e} .. {ref_obj.max():.2e}"
    )
    for name, q1, secs, note in rows:
        d_ref = np.linalg.norm(tips(q1) - ref_tips, axis=-1)
        d_tgt = np.linalg.norm(tips(q1) - targets[:, FINGERTIPS], axis=-1).max()
        obj = np.array([objective(ref_ik, a, b, t) for a, b, t in zip(q0, q1, targets, strict=True)])
        excess = np.max(obj - ref_obj)  # absolute: quadprog's objective itself spans orders of magnitude
        print(
            f"  {name:45s} fingertips vs quadprog's: max {1e3 * d_ref.max():9.4f} mm, median "
            f"{1e3 * np.median(d_ref):9.4f} mm; to target max {1e3 * d_tgt:8.3f} mm; "
            f"objective above quadprog's max {excess:9.2e}; {secs:6.2f} s {note}",
            flush=True,
        )


if __name__ == "__main__":
    main()
