"""Which Φ dimensions still tell a grid's policies from the reference, and what D saw while training.

    python -m apr_learning.eval.separation GRID --reference REF.npz [--song stan ...] \\
        [--report [SONG=]reference_report.json ...] [--top 15]

For every song of an ``apr_learning.experiment`` grid (``GRID/runs/SONG/METHOD/seedS``) it compares
the reference's Φ with Φ of each run's best-F1 evaluation episode (``eval/rollouts/best.npz``) and of
the IK prior's (``GRID/SONG/rollouts/ik_prior.npz``), per dimension: the standardised mean
difference SMD = (policy − reference) / pooled sd (both hands pooled, as D sees them), per seed and as
mean ± sd over seeds. Φ of an episode is recomputed from its joint angles with
``apr_hand.features.hand_features``, the function the reference and the env share. A reference report
(``python -m apr_learning.eval.reference_report``) adds which of those dimensions no single residual
probe could reach: the "why" beside the "which". Per APR seed it also lists D's held-out accuracy,
its top separation and the style reward at the first and last evaluation, and the last tells, from
the run's TensorBoard. Writes ``GRID/SONG/separation.md`` and ``.csv``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from apr_hand.constants import SIDES
from apr_hand.features import hand_features

from apr_learning.eval.known_answer import first_last
from apr_learning.eval.reference_report import (
    ReferenceReportError,
    load_reference_phi,
    standardised_mean_difference,
)
from apr_learning.eval.rollout import RolloutFormatError, load_rollout
from apr_learning.eval.sweep_table import last_scalars
from apr_learning.eval.tables import compared_pair, method_label, method_order
from apr_learning.rl.disc_diagnostics import PHI_NAMES


class SeparationError(RuntimeError):
    """A grid or reference this summary cannot use (the message says which and how to fix it)."""


def episode_phi(rollout_path: Path) -> np.ndarray:
    """Φ (2T, 41) of both hands of an evaluation episode (left then right), from its joint angles."""
    rollout = load_rollout(rollout_path)
    q = rollout.hand_joints  # (T, 2, 24)
    return np.concatenate([hand_features(s, q[:, h], rollout.control_dt) for h, s in enumerate(SIDES)])


def grid_smd(grid: Path, song: str, reference: np.ndarray) -> dict[str, dict[int, np.ndarray]]:
    """method → seed → SMD (41,) of that run's best episode; the IK prior under method "ik_prior"."""
    out: dict[str, dict[int, np.ndarray]] = {}
    prior = grid / song / "rollouts" / "ik_prior.npz"
    if prior.is_file():
        out["ik_prior"] = {0: standardised_mean_difference(episode_phi(prior), reference)}
    for best in sorted((grid / "runs" / song).glob("*/seed*/eval/rollouts/best.npz")):
        run = best.parents[2]
        out.setdefault(run.parent.name, {})[int(run.name.removeprefix("seed"))] = (
            standardised_mean_difference(episode_phi(best), reference)
        )
    return out


def discriminator_rows(grid: Path, song: str) -> list[dict[str, Any]]:
    """One row per seed of our method (APR): D's held-out accuracy, top separation and style reward,
    first and last evaluation, and the last tells."""
    rows = []
    for run in sorted((grid / "runs" / song / str(compared_pair()[0])).glob("seed*")):
        if not (run / "tb").is_dir():
            continue
        tells = last_scalars(run / "tb").get("tells", "")
        rows.append({"seed": int(run.name.removeprefix("seed")), **first_last(run), "tells": tells})
    return rows


def unreachable_dims(report: Path | None) -> set[str]:
    """Names of the Φ dimensions a reference report flagged out of the residual's reach."""
    if report is None:
        return set()
    try:
        doc = json.loads(Path(report).read_text())
        return {d["name"] for d in doc["dimensions"] if d["unreachable"]}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SeparationError(
            f"{report}: not a reference_report.json ({exc}); make one with python -m "
            "apr_learning.eval.reference_report"
        ) from exc


def _mean_sd(by_seed: dict[int, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    stack = np.stack(list(by_seed.values()))
    return stack.mean(0), (stack.std(0, ddof=1) if len(stack) > 1 else np.zeros(stack.shape[1]))


def dimension_rows(smd: dict[str, dict[int, np.ndarray]], unreachable: set[str]) -> list[dict[str, Any]]:
    """Per Φ dimension: mean ± sd SMD of each method over seeds, and the report's flag; sorted by our
    method's (APR's) |mean SMD| (else the first method's)."""
    order = method_order()
    methods = [m for m in order if m in smd] + sorted(set(smd) - set(order))
    stats = {m: _mean_sd(smd[m]) for m in methods}
    ours = compared_pair()[0]
    key = ours if ours in stats else methods[0]
    rows = []
    for d, name in enumerate(PHI_NAMES):
        row: dict[str, Any] = {"dim": name, "unreachable": name in unreachable}
        for m in methods:
            row[f"{m}_smd"], row[f"{m}_sd"] = float(stats[m][0][d]), float(stats[m][1][d])
            row[f"{m}_seeds"] = len(smd[m])
        rows.append(row)
    return sorted(rows, key=lambda r: -abs(r[f"{key}_smd"]))


def _fl(row: dict[str, Any], tag: str, fmt: str) -> str:
    if tag not in row:
        return "–"
    a, b = row[tag]
    return f"{fmt.format(a)} → {fmt.format(b)}"


def markdown(song: str, reference: str, meta: dict, d_rows: list[dict], dims: list[dict], top: int) -> str:
    methods = [k.removesuffix("_smd") for k in dims[0] if k.endswith("_smd")] if dims else []
    # A rollout reference says so in its metadata; a bag's dataset by the bag's name (bags/README.md).
    synthetic = meta.get("synthetic") or any("synthetic" in str(b) for b in meta.get("source_bags", []))
    synthetic = " (**synthetic**)" if synthetic else ""
    lines = [
        f"# Which Φ dimensions still separate: {song}",
        "",
        f"Reference: `{reference}`{synthetic}. SMD = (policy − reference) / pooled sd of each run's "
        "best-F1 evaluation episode, both hands pooled; mean ± sd over seeds. *out of reach*: flagged "
        "by the reference report (no single residual probe brings the prior's mean within 1 sd).",
        "",
    ]
    ours = str(compared_pair()[0])
    if d_rows:
        lines += [
            f"## The discriminator ({method_label(ours)} runs, first → last evaluation)",
            "",
            "| seed | D held-out accuracy | top separation (sd) | style reward | last tells |",
            "|---:|---|---|---|---|",
        ]
        for r in d_rows:
            lines.append(
                f"| {r['seed']} | {_fl(r, 'apr_diag/accuracy', '{:.2f}')} | "
                f"{_fl(r, 'apr_diag/separation_top1', '{:.2f}')} | "
                f"{_fl(r, 'charts/reward_style', '{:.3f}')} | {r['tells']} |"
            )
        lines.append("")
    header = " | ".join(f"{method_label(m)} SMD" for m in methods)
    sort_by = method_label(ours if ours in methods else methods[0])
    lines += [
        f"## Per dimension (the {top} largest |SMD| of {sort_by})",
        "",
        f"| Φ dim | {header} | out of reach |",
        "|---|" + "---:|" * len(methods) + "---|",
    ]
    for r in dims[:top]:
        cells = " | ".join(
            f"{r[f'{m}_smd']:+.2f}" + (f" ± {r[f'{m}_sd']:.2f}" if r[f"{m}_seeds"] > 1 else "")
            for m in methods
        )
        lines.append(f"| {r['dim']} | {cells} | {'**yes**' if r['unreachable'] else ''} |")
    if ours in methods:
        apart = [r for r in dims if abs(r[f"{ours}_smd"]) > 1.0]
        flagged = [r["dim"] for r in apart if r["unreachable"]]
        why = (
            f"; {len(flagged)} of them out of reach per the report ({', '.join(flagged)})."
            if flagged
            else "."
        )
        lines += [
            "",
            f"{len(apart)} of {len(dims)} dimensions are more than 1 sd apart under "
            f"{method_label(ours)}{why}",
        ]
    return "\n".join(lines) + "\n"


def write_csv(path: Path, dims: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(dims[0]))
        writer.writeheader()
        writer.writerows(dims)


def summarise(grid: Path, song: str, reference: Path, report: Path | None, top: int) -> Path:
    """Write ``GRID/SONG/separation.md`` and ``.csv``; returns the .md path."""
    try:
        ref_phi, meta = load_reference_phi(reference)
    except ReferenceReportError as exc:
        raise SeparationError(str(exc)) from exc
    try:
        smd = grid_smd(grid, song, ref_phi)
    except RolloutFormatError as exc:
        raise SeparationError(str(exc)) from exc
    if not smd:
        raise SeparationError(
            f"{grid}: no evaluated runs of {song!r} (runs/{song}/METHOD/seedS/eval/rollouts/best.npz); "
            f"evaluate them with python -m apr_learning.experiment --eval-only --out {grid} --song {song} ..."
        )
    dims = dimension_rows(smd, unreachable_dims(report))
    out = grid / song
    out.mkdir(parents=True, exist_ok=True)
    md = out / "separation.md"
    md.write_text(markdown(song, str(reference), meta, discriminator_rows(grid, song), dims, top))
    write_csv(md.with_suffix(".csv"), dims)
    return md


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m apr_learning.eval.separation", description=__doc__.splitlines()[0]
    )
    ap.add_argument("grid", type=Path, help="experiment grid folder (runs/SONG/METHOD/seedS)")
    ap.add_argument("--reference", type=Path, required=True, help="the reference .npz (or bag) the runs used")
    ap.add_argument("--song", action="append", default=None, help="song folder under runs/ (default: all)")
    ap.add_argument(
        "--report", action="append", default=[], metavar="[SONG=]JSON",
        help="reference_report.json with the out-of-reach flags of one song (SONG=JSON) or all (repeatable)",
    )  # fmt: skip
    ap.add_argument("--top", type=int, default=15, help="dimensions shown in the Markdown table")
    args = ap.parse_args(argv)
    songs = args.song or sorted(p.name for p in (args.grid / "runs").glob("*") if p.is_dir())
    if not songs:
        print(f"separation: {args.grid / 'runs'} has no songs; is it an experiment grid?", file=sys.stderr)
        return 2
    reports = dict(r.split("=", 1) if "=" in r else ("", r) for r in args.report)
    try:
        for song in songs:
            report = reports.get(song, reports.get(""))
            md = summarise(args.grid, song, args.reference, Path(report) if report else None, args.top)
            print(f"wrote {md}")
    except SeparationError as exc:
        print(f"separation: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
