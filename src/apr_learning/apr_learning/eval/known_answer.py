"""Summary of the known-answer checks of the APR machinery (``scripts/known_answer.sh``).

    python -m apr_learning.eval.known_answer OUT

``OUT/prior``: APR (and PianoMime) trained against Φ of the IK prior's own rollout; ``OUT/offset``:
APR trained against the prior under a fixed reachable residual offset (``reference_offset.npz``).
Per APR run it reads D's held-out accuracy, its top separation and the style reward at the first
and last evaluation (TensorBoard ``apr_diag/*``, ``charts/reward_style``) and, from the best-F1
evaluation episode (``eval/rollouts/best.npz``), the policy's joint-angle features q̄ against the
reference's: the standardised mean difference SMD per q̄ dimension, at the start (the prior's own
rollout, ``reference_prior.npz``) and at the end (the policy). Writes ``OUT/summary.md``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Final

import numpy as np
from apr_hand.features import Q_SLICE, normalize_joint_angles
from apr_hand.spec import FEATURE_JOINTS

from apr_learning.dataset.build import ReferenceDatasetError, load_reference
from apr_learning.eval.naturalness import hand_to_feature_joints
from apr_learning.eval.reference_report import standardised_mean_difference
from apr_learning.eval.rollout import load_rollout
from apr_learning.eval.tb_reader import read_scalars

DIAG_TAGS: Final[tuple[str, ...]] = ("apr_diag/accuracy", "apr_diag/separation_top1", "charts/reward_style")
TARGET_SMD: Final[float] = 0.5  # the offset's target dimensions: |SMD(prior, offset)| at least this


def policy_q_bar(rollout_path: Path) -> np.ndarray:
    """(2T, 18) q̄ of both hands of an evaluation episode (the Φ joint-angle block)."""
    q18 = hand_to_feature_joints(load_rollout(rollout_path).hand_joints)  # (T, 2, 18)
    return normalize_joint_angles(q18.reshape(-1, len(FEATURE_JOINTS)))


def first_last(run_dir: Path) -> dict[str, tuple[float, float]]:
    """tag -> (value at the first evaluation, at the last) for ``DIAG_TAGS`` logged by the run."""
    curves = read_scalars(run_dir / "tb", DIAG_TAGS)
    return {tag: (float(v[0]), float(v[-1])) for tag, (_, v) in curves.items() if len(v)}


def run_rows(out: Path, variant: str, reference: np.ndarray, prior: np.ndarray) -> list[dict]:
    """One row per APR seed of ``variant``: D diagnostics first/last and q̄ SMD start/end."""
    start = standardised_mean_difference(prior, reference)
    targets = np.flatnonzero(np.abs(start) >= TARGET_SMD)
    rows = []
    for run_dir in sorted((out / variant / "runs").glob("*/apr/seed*")):
        best = run_dir / "eval" / "rollouts" / "best.npz"
        if not best.is_file():
            continue
        end = standardised_mean_difference(policy_q_bar(best), reference)
        pick = targets if len(targets) else np.arange(len(start))
        rows.append(
            {
                "seed": run_dir.name,
                "diag": first_last(run_dir),
                "targets": [FEATURE_JOINTS[i] for i in pick],
                "smd_start": float(np.abs(start[pick]).mean()),
                "smd_end": float(np.abs(end[pick]).mean()),
                "smd_max_end": float(np.abs(end).max()),
            }
        )
    return rows


def markdown(out: Path, rows: dict[str, list[dict]], song: str = "stan") -> str:
    lines = [
        "# Known-answer checks of the APR machinery",
        "",
        f"Reference **synthetic**: Φ of the IK prior's own `{song}` rollout (`prior`), and of the prior",
        "under a fixed residual offset, MCP flexed and PIP/DIP extended on the four long fingers of both",
        "hands (`offset`). q̄ SMD: mean |SMD| of the q̄ dimensions the offset moves by ≥ 0.5 sd (all",
        "18 for `prior`), policy (best-F1 evaluation episode) vs reference, at the start (the prior's",
        "own rollout) and at the end.",
        "",
        "| reference | seed | D acc. first → last | top separation (sd) first → last | r_S first → last "
        "| q̄ SMD start → end | max q̄ SMD end |",
        "|---|---|---|---|---|---|---:|",
    ]
    for variant, rs in rows.items():
        for r in rs:
            d = r["diag"]

            def fl(tag: str, fmt: str = "{:.2f}", d=d) -> str:
                return " → ".join(fmt.format(x) for x in d[tag]) if tag in d else "–"

            lines.append(
                f"| {variant} | {r['seed']} | {fl('apr_diag/accuracy')} | {fl('apr_diag/separation_top1')} | "
                f"{fl('charts/reward_style')} | {r['smd_start']:.2f} → {r['smd_end']:.2f} | "
                f"{r['smd_max_end']:.2f} |"
            )
    targets = next((r["targets"] for r in rows.get("offset", [])), [])
    lines += ["", f"Offset target dimensions: {', '.join('q_' + t for t in targets) or '–'}."]
    table = out / "prior" / song / "table.md"
    if table.is_file():
        lines += ["", "APR vs PianoMime against the prior's own posture (`prior/stan/table.md`):", ""]
        lines += [ln for ln in table.read_text().splitlines() if ln.startswith("|")]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="known_answer", description=__doc__.split("\n")[0])
    parser.add_argument("out", type=Path, help="the folder scripts/known_answer.sh wrote")
    args = parser.parse_args(argv)
    try:
        prior_tr, prior_meta = load_reference(args.out / "reference_prior.npz")
        prior = prior_tr[:, Q_SLICE].astype(np.float64)
        refs = {
            "prior": prior,
            "offset": load_reference(args.out / "reference_offset.npz")[0][:, Q_SLICE].astype(np.float64),
        }
    except ReferenceDatasetError as exc:
        print(f"known_answer: error: {exc} (run scripts/known_answer.sh first)", file=sys.stderr)
        return 2
    rows = {v: run_rows(args.out, v, ref, prior) for v, ref in refs.items()}
    md = markdown(args.out, rows, str(prior_meta.get("rollout", {}).get("song", "stan")))
    (args.out / "summary.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
