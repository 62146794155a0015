"""Before training for a reference: how far its posture is from the IK prior's, and whether a residual
policy can get there at all.

    python -m apr_learning.eval.reference_report REF --song stan [--songs-dir D] [--out DIR]
           [--seed 0] [--max-steps N] [--flag-sd 1.0] [--no-probes]

``REF`` is a reference dataset (``.npz`` from ``python -m apr_learning.dataset``) or a bag (built the
same way on the fly). The report plays the song with the IK prior alone (zero residual on the
hands, the pedal following the goal; ``--seed``) and compares its per-hand Φ (both hands pooled, as
the discriminator sees them) with the reference's Φ(s_t), dimension by dimension:

* mean ± sd of both, and the standardised mean difference SMD = (prior − reference) / pooled sd
  (pooled sd = √((sd_ref² + sd_prior²) / 2));
* the **reach** of the residual: one rollout per probe, each holding one actuator's residual at
  +1 or −1 (the most a policy can do within α) on both hands for the whole song, for the actuator
  of every feature joint (the tendon actuator for J1/J2) and the forearm height. A dimension's
  reachable means span the prior's and every probe's mean; its *gap* is the reference mean's
  distance from that span in pooled sd;
* **unreachable** dimensions: gap > ``--flag-sd`` (1.0). A discriminator separates those whatever
  the policy learns (the single-actuator probes bound each joint's own lever; combined actions may
  reach a little further, which is why this is a flag and not a proof).

Writes ``OUT/reference_report.md`` (the tables), ``reference_report.csv`` (one row per Φ dimension),
``reference_report.json`` and ``reference_distributions.png`` (reference vs prior per dimension).
A 36 h training run against a reference with many flagged dimensions will not fool D.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
from apr_hand.spec import (
    FEATURE_DIM,
    FEATURE_JOINTS,
    HAND_ACTUATORS,
    TENDON_ACTUATOR_JOINTS,
)

from apr_learning.dataset.rollout_reference import prior_with_offsets
from apr_learning.rl.disc_diagnostics import PHI_NAMES

DEFAULT_FLAG_SD: Final[float] = 1.0
FOREARM_HEIGHT: Final[str] = "A_forearm_tz"


class ReferenceReportError(RuntimeError):
    """A reference or song the report cannot use (the message says which and how to fix it)."""


# ------------------------------------------------------------------------------------- pure math
@dataclass(frozen=True)
class DimensionStats:
    """One Φ dimension: reference vs IK prior, and what the residual probes reached."""

    name: str
    ref_mean: float
    ref_sd: float
    prior_mean: float
    prior_sd: float
    smd: float  # (prior - reference) / pooled sd
    reach_lo: float  # lowest mean among the prior and the probes
    reach_hi: float
    gap_sd: float  # distance of the reference mean from [reach_lo, reach_hi], in pooled sd
    best_probe: str  # the probe whose mean came closest to the reference ("prior": none helped)
    unreachable: bool


def pooled_sd(sd_a: np.ndarray, sd_b: np.ndarray) -> np.ndarray:
    """√((a² + b²) / 2), floored so that a constant dimension does not divide by zero."""
    return np.maximum(np.sqrt((np.square(sd_a) + np.square(sd_b)) / 2.0), 1e-9)


def standardised_mean_difference(prior: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Per column, (mean prior − mean reference) / pooled sd; both (N, D)."""
    return (prior.mean(0) - reference.mean(0)) / pooled_sd(prior.std(0), reference.std(0))


def reach_gap(ref_mean: np.ndarray, reach_means: np.ndarray, sd: np.ndarray) -> np.ndarray:
    """How far (in ``sd``) each dimension's reference mean lies outside the span of the reachable
    means ``reach_means`` (K, D) (0 inside it)."""
    lo, hi = reach_means.min(0), reach_means.max(0)
    return np.maximum(np.maximum(lo - ref_mean, ref_mean - hi), 0.0) / sd


def dimension_stats(
    reference: np.ndarray,
    prior: np.ndarray,
    probe_means: dict[str, np.ndarray],
    flag_sd: float = DEFAULT_FLAG_SD,
    names: Sequence[str] = PHI_NAMES,
) -> list[DimensionStats]:
    """Per-dimension table of reference (N, D) vs prior (M, D) Φ and the probes' mean Φ (D,) each."""
    ref_mean, prior_mean = reference.mean(0), prior.mean(0)
    sd = pooled_sd(reference.std(0), prior.std(0))
    labels = ["prior", *probe_means]
    means = np.stack([prior_mean, *probe_means.values()])
    gap = reach_gap(ref_mean, means, sd)
    closest = np.argmin(np.abs(means - ref_mean), axis=0)
    smd = (prior_mean - ref_mean) / sd
    return [
        DimensionStats(
            name=names[d],
            ref_mean=float(ref_mean[d]),
            ref_sd=float(reference[:, d].std()),
            prior_mean=float(prior_mean[d]),
            prior_sd=float(prior[:, d].std()),
            smd=float(smd[d]),
            reach_lo=float(means[:, d].min()),
            reach_hi=float(means[:, d].max()),
            gap_sd=float(gap[d]),
            best_probe=labels[int(closest[d])],
            unreachable=bool(gap[d] > flag_sd),
        )
        for d in range(reference.shape[1])
    ]


def feature_joint_actuators() -> list[str]:
    """The actuator that moves each feature joint (A_<joint>, or the tendon actuator of a J1/J2),
    once each in FEATURE_JOINTS order, then the forearm height (fingertip heights, wrist posture)."""
    out: list[str] = []
    for joint in FEATURE_JOINTS:
        direct = f"A_{joint}"
        tendon = [a for a, joints in TENDON_ACTUATOR_JOINTS.items() if joint in joints]
        actuator = direct if direct in HAND_ACTUATORS else (tendon[0] if tendon else None)
        if actuator is not None and actuator not in out:
            out.append(actuator)
    return out + [FOREARM_HEIGHT]


# ------------------------------------------------------------------------------------- rollouts
@dataclass
class ProbeResult:
    """One rollout: its label, pooled per-hand Φ (2T, 41) and task/naturalness scores."""

    label: str
    phi: np.ndarray
    scores: dict[str, float]


def play_probe(env: Any, label: str, residual_of: Callable[[], np.ndarray], seed: int, max_steps: int | None):
    """Play one episode with ``residual_of()`` as every step's residual; Φ of both hands pooled."""
    from apr_sim.env.episode import play

    from apr_learning.eval.metrics import score_rollout
    from apr_learning.eval.rollout import Rollout

    episode = play(env, lambda _obs: residual_of(), seed=seed, max_steps=max_steps)
    phi = np.concatenate([np.asarray(i["apr_features"], dtype=np.float64) for i in episode.infos])
    rollout = Rollout.from_infos(episode.infos, control_dt=env.config.control_dt, seed=seed)
    scores = {k: float(v) for k, v in score_rollout(rollout).items() if k in ("f1", "cpsi", "bse", "fac")}
    return ProbeResult(label, phi.reshape(-1, FEATURE_DIM), scores)


def run_probes(env: Any, seed: int, max_steps: int | None, probes: bool = True) -> list[ProbeResult]:
    """The IK prior's rollout, then (``probes``) one per actuator and sign of ``feature_joint_actuators``."""
    results = [play_probe(env, "prior", env.prior_residual, seed, max_steps)]
    if not probes:
        return results
    for actuator in feature_joint_actuators():
        for sign in (+1.0, -1.0):
            label = f"{actuator} {'+' if sign > 0 else '-'}1"
            print(f"[reference_report] probe {label}", file=sys.stderr, flush=True)
            residual = prior_with_offsets(env, {actuator: sign})
            results.append(play_probe(env, label, residual, seed, max_steps))
    return results


# ------------------------------------------------------------------------------------- inputs
def load_reference_phi(path: str | Path) -> tuple[np.ndarray, dict]:
    """Φ(s_t) (N, 41) of a reference .npz, or of a bag (folder or .mcap/.db3) built on the fly."""
    from apr_learning.dataset.build import DatasetError, build_dataset, load_reference

    path = Path(path)
    try:
        if path.is_file() and path.suffix == ".npz":
            transitions, meta = load_reference(path)
        elif path.exists():
            ds = build_dataset([path])
            transitions, meta = ds.transitions, ds.metadata
        else:
            raise ReferenceReportError(f"{path}: no such reference (give an .npz or a bag)")
    except DatasetError as exc:
        raise ReferenceReportError(str(exc)) from exc
    if transitions.shape[0] < 2:
        raise ReferenceReportError(f"{path}: {transitions.shape[0]} transitions; record a longer clip")
    return np.asarray(transitions[:, :FEATURE_DIM], dtype=np.float64), meta


# ------------------------------------------------------------------------------------- outputs
def markdown(
    stats: list[DimensionStats], runs: list[ProbeResult], reference: str, song: str, flag_sd: float
) -> str:
    flagged = [s for s in stats if s.unreachable]
    lines = [
        f"# Reference report: {reference} on {song}",
        "",
        f"{len(flagged)} of {len(stats)} Φ dimensions are out of the residual's reach "
        f"(gap > {flag_sd:g} pooled sd): {', '.join(s.name for s in flagged) or 'none'}.",
        "",
        "| Φ dim | reference mean ± sd | IK prior mean ± sd | SMD | reachable means | gap (sd) | closest |",
        "|---|---|---|---:|---|---:|---|",
    ]
    for s in sorted(stats, key=lambda s: -abs(s.smd)):
        mark = " **unreachable**" if s.unreachable else ""
        lines.append(
            f"| {s.name} | {s.ref_mean:.3f} ± {s.ref_sd:.3f} | {s.prior_mean:.3f} ± {s.prior_sd:.3f} | "
            f"{s.smd:+.2f} | {s.reach_lo:.3f} … {s.reach_hi:.3f} | {s.gap_sd:.2f}{mark} | {s.best_probe} |"
        )
    lines += ["", "| rollout | F1 | cPSI | BSE | FAC |", "|---|---:|---:|---:|---:|"]
    for r in runs:
        sc = r.scores
        lines.append(
            f"| {r.label} | {sc.get('f1', float('nan')):.3f} | {sc.get('cpsi', float('nan')):.4f} | "
            f"{sc.get('bse', float('nan')):.4f} | {sc.get('fac', float('nan')):.4f} |"
        )
    return "\n".join(lines) + "\n"


def plot_distributions(
    reference: np.ndarray, prior: np.ndarray, stats: list[DimensionStats], path: Path
) -> Path:
    """One panel per Φ dimension: reference vs prior histograms, unreachable ones titled in red."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 7
    rows = -(-reference.shape[1] // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 1.9 * rows))
    for d, ax in enumerate(axes.flat):
        if d >= reference.shape[1]:
            ax.axis("off")
            continue
        both = np.concatenate([reference[:, d], prior[:, d]])
        bins = np.linspace(both.min(), both.max() + 1e-9, 30)
        ax.hist(reference[:, d], bins, density=True, alpha=0.55, label="reference", color="tab:blue")
        ax.hist(prior[:, d], bins, density=True, alpha=0.55, label="IK prior", color="tab:orange")
        s = stats[d]
        ax.set_title(f"{s.name}  SMD {s.smd:+.1f}", fontsize=8, color="tab:red" if s.unreachable else "black")
        ax.tick_params(labelsize=6)
        ax.set_yticks([])
    axes.flat[0].legend(fontsize=6)
    fig.suptitle("Φ per dimension: reference vs IK prior (red: out of the residual's reach)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def write_report(out: Path, stats: list[DimensionStats], runs: list[ProbeResult], md: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "reference_report.md").write_text(md)
    with open(out / "reference_report.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(asdict(stats[0])))
        writer.writeheader()
        writer.writerows(asdict(s) for s in stats)
    doc = {"dimensions": [asdict(s) for s in stats], "rollouts": {r.label: r.scores for r in runs}}
    (out / "reference_report.json").write_text(json.dumps(doc, indent=1))


# ------------------------------------------------------------------------------------- CLI
def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="reference_report", description=__doc__.split("\n")[0])
    parser.add_argument("reference", type=Path, help="reference .npz or bag")
    parser.add_argument("--song", default="stan", help="song name, MIDI or PianoMime folder")
    parser.add_argument("--songs-dir", default=None, help="folder of songs (PianoMime folders, MIDIs)")
    parser.add_argument("--out", type=Path, default=Path("out/reference_report"), help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="env reset seed of every rollout")
    parser.add_argument("--max-steps", type=int, default=None, help="play only the first N steps")
    parser.add_argument("--flag-sd", type=float, default=DEFAULT_FLAG_SD, help="unreachable above this gap")
    parser.add_argument("--no-probes", action="store_true", help="reference vs prior only (one rollout)")
    args = parser.parse_args(argv)
    if args.flag_sd <= 0 or (args.max_steps is not None and args.max_steps < 2):
        parser.error("--flag-sd must be > 0 and --max-steps ≥ 2")
    try:
        reference, _meta = load_reference_phi(args.reference)
        from apr_sim.env.piano_env import PianoEnv
        from apr_sim.world.songs import SongFormatError, UnknownSongError

        try:
            env = PianoEnv(args.song, songs_dir=args.songs_dir)
        except (UnknownSongError, SongFormatError) as exc:
            raise ReferenceReportError(str(exc)) from exc
    except ReferenceReportError as exc:
        print(f"reference_report: error: {exc}", file=sys.stderr)
        return 2
    runs = run_probes(env, args.seed, args.max_steps, probes=not args.no_probes)
    stats = dimension_stats(reference, runs[0].phi, {r.label: r.phi.mean(0) for r in runs[1:]}, args.flag_sd)
    md = markdown(stats, runs, str(args.reference), args.song, args.flag_sd)
    write_report(args.out, stats, runs, md)
    plot_distributions(reference, runs[0].phi, stats, args.out / "reference_distributions.png")
    print(md)
    print(
        f"[reference_report] wrote {args.out}/reference_report.md, .csv, .json, reference_distributions.png"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
