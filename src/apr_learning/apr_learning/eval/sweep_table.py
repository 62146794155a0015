"""The table of a one-factor-at-a-time sweep: one row per variant grid, its change, scores and D's state.

    python -m apr_learning.eval.sweep_table results/stan_cpu_sweep [--song stan] [--baseline default]

Each sub-folder of the sweep folder is an ``apr_learning.experiment`` grid (``scripts/
stan_cpu_sweep.sh`` makes them). A row per (variant, method, seed) run with a finished
evaluation (``eval_best.json``): the TrainConfig fields that differ from the baseline variant's run
of the same method, F1 / cPSI / BSE / FAC of the best-F1 checkpoint with Δ against the baseline, and
for APR runs the discriminator's held-out accuracy, mean style reward and top tells at the last
evaluation (from TensorBoard); then, for every (variant, method) run with several seeds, the mean ±
sample std over them. Writes ``sweep.md`` and ``sweep.csv`` into the sweep folder.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from apr_learning.eval.tables import write_rows_csv
from apr_learning.rl.config import load_config
from apr_learning.rl.config_tree import flatten

METRICS = ("f1", "cpsi", "bse", "fac")


@dataclass
class SweepRun:
    """One finished run of a sweep variant."""

    variant: str
    method: str
    seed: int
    config: dict[str, Any]
    scores: dict[str, float]
    diagnostics: dict[str, Any]


def last_scalars(tb_dir: Path) -> dict[str, Any]:
    """The last value of each ``apr_diag/*`` and ``charts/reward_style`` scalar, and the last tells text."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(tb_dir), size_guidance={"scalars": 0, "tensors": 0})
    ea.Reload()
    out: dict[str, Any] = {}
    for tag in ea.Tags()["scalars"]:
        if tag.startswith("apr_diag/") or tag == "charts/reward_style":
            out[tag] = ea.Scalars(tag)[-1].value
    for tag in ea.Tags().get("tensors", []):
        if tag.startswith("apr_diag/tells"):
            out["tells"] = ea.Tensors(tag)[-1].tensor_proto.string_val[0].decode()
    return out


def find_runs(sweep_dir: Path, song: str) -> list[SweepRun]:
    """Every evaluated run under ``sweep_dir/VARIANT/runs/SONG/METHOD/seedS``."""
    runs = []
    for eval_file in sorted(sweep_dir.glob(f"*/runs/{song}/*/seed*/eval_best.json")):
        run_dir = eval_file.parent
        variant = run_dir.parents[3].name
        scores = json.loads(eval_file.read_text())["scores"]
        cfg = load_config(run_dir).to_dict()
        diag = last_scalars(run_dir / "tb") if (run_dir / "tb").is_dir() else {}
        runs.append(SweepRun(variant, cfg["method"], int(cfg["seed"]), cfg, scores, diag))
    return runs


IGNORED_KEYS = frozenset({"seed", "reference", "songs_dir", "run.device"})


def config_change(cfg: dict[str, Any], base: dict[str, Any]) -> str:
    """``key=value`` of every (dotted) key, but paths and the seed, whose value differs from ``base``."""
    cfg, base = flatten(cfg), flatten(base)
    keys = sorted(k for k in cfg if k not in IGNORED_KEYS and cfg[k] != base.get(k))
    return ", ".join(f"{k}={cfg[k]}" for k in keys) or "(paper defaults)"


def sweep_rows(runs: list[SweepRun], baseline: str) -> list[dict[str, Any]]:
    """Rows sorted baseline first, then by variant; Δ of each metric vs the baseline's run of the
    same method and seed (NaN where the baseline has no such seed)."""
    base = {(r.method, r.seed): r for r in runs if r.variant == baseline}
    rows = []
    for r in sorted(runs, key=lambda r: (r.variant != baseline, r.variant, r.method, r.seed)):
        same = [b for (m, _), b in sorted(base.items()) if m == r.method]
        ref = base.get((r.method, r.seed))
        row: dict[str, Any] = {
            "variant": r.variant,
            "method": r.method,
            "seed": r.seed,
            "change": config_change(r.config, same[0].config) if same else "?",
        }
        for m in METRICS:
            row[m] = r.scores[m]
            row[f"d_{m}"] = r.scores[m] - ref.scores[m] if ref else float("nan")
        row["d_accuracy"] = r.diagnostics.get("apr_diag/accuracy", float("nan"))
        row["reward_style"] = r.diagnostics.get("charts/reward_style", float("nan"))
        row["tells"] = r.diagnostics.get("tells", "")
        rows.append(row)
    return rows


def sweep_markdown(rows: list[dict[str, Any]], baseline: str, note: str = "") -> str:
    """The Markdown table of :func:`sweep_rows` (Δ in parentheses)."""
    lines = [
        "| variant | method | seed | change | F1 | cPSI | BSE | FAC | D acc. | r_S | top tells |",
        "|---|---|---:|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        is_base = r["variant"] == baseline
        cells = []
        for m, fmt in zip(METRICS, ("{:.3f}", "{:.4f}", "{:.4f}", "{:.4f}"), strict=True):
            cell = fmt.format(r[m])
            if not is_base and r[f"d_{m}"] == r[f"d_{m}"]:
                cell += f" ({r[f'd_{m}']:+.3f})" if m == "f1" else f" ({r[f'd_{m}']:+.4f})"
            cells.append(cell)
        acc = "–" if r["d_accuracy"] != r["d_accuracy"] else f"{r['d_accuracy']:.2f}"
        rs = "–" if r["reward_style"] != r["reward_style"] else f"{r['reward_style']:.3f}"
        tells = ", ".join(t.split(":")[0] for t in r["tells"].split(", ")[:3]) if r["tells"] else ""
        head = f"| {r['variant']} | {r['method']} | {r['seed']} | {r['change']} | "
        lines.append(head + " | ".join(cells) + f" | {acc} | {rs} | {tells} |")
    out = "\n".join(lines) + "\n"
    return out + (f"\n{note}\n" if note else "")


def seed_summary(runs: list[SweepRun]) -> str:
    """Mean ± sample std over seeds of each (variant, method) with more than one seed, as Markdown
    (empty when there is none)."""
    import numpy as np

    groups: dict[tuple[str, str], list[SweepRun]] = {}
    for r in runs:
        groups.setdefault((r.variant, r.method), []).append(r)
    lines = []
    for (variant, method), rs in sorted(groups.items()):
        if len(rs) < 2:
            continue
        cells = []
        for m in METRICS:
            v = np.array([r.scores[m] for r in rs])
            cells.append(f"{v.mean():.4f} ± {v.std(ddof=1):.4f}")
        seeds = ",".join(str(r.seed) for r in sorted(rs, key=lambda r: r.seed))
        lines.append(f"| {variant} | {method} | {seeds} | " + " | ".join(cells) + " |")
    if not lines:
        return ""
    head = "| variant | method | seeds | F1 | cPSI | BSE | FAC |\n|---|---|---|---:|---:|---:|---:|\n"
    return "### Over seeds (mean ± sample std)\n\n" + head + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep_dir", type=Path, help="folder of variant grids (scripts/stan_cpu_sweep.sh)")
    ap.add_argument("--song", default="stan", help="song slug of the runs (folder name under runs/)")
    ap.add_argument("--baseline", default="default", help="variant the others are compared with")
    ap.add_argument("--note", default="", help="a line printed under the table")
    args = ap.parse_args(argv)
    runs = find_runs(args.sweep_dir, args.song)
    if not runs:
        raise SystemExit(
            f"error: no evaluated runs under {args.sweep_dir}/*/runs/{args.song}/ (run the sweep first)"
        )
    rows = sweep_rows(runs, args.baseline)
    write_rows_csv(args.sweep_dir / "sweep.csv", list(rows[0]), rows)
    text = sweep_markdown(rows, args.baseline, args.note)
    if summary := seed_summary(runs):
        text += "\n" + summary
    (args.sweep_dir / "sweep.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
