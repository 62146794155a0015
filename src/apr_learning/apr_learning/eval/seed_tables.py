"""Table III over seeds: mean ± std of F1/cPSI/BSE/FAC per (song, method), Δ % of the means vs PianoMime."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from apr_learning.eval.tables import (
    DELTA_LABEL,
    DELTA_METHOD,
    METRIC_DIGITS,
    METRIC_HEADERS,
    TABLE_METRICS,
    MethodResult,
    compared_pair,
    delta_percent,
    method_label,
    method_order,
    write_rows_csv,
)


def seed_stats(values: Sequence[float]) -> tuple[float, float]:
    """(mean, sample std with ddof=1; 0 for a single seed) of finite values; NaNs when none."""
    arr = np.asarray([v for v in values if math.isfinite(v)], dtype=np.float64)
    if arr.size == 0:
        return math.nan, math.nan
    return float(arr.mean()), float(arr.std(ddof=1)) if arr.size > 1 else 0.0


def seed_rows(results: Sequence[MethodResult]) -> list[dict[str, object]]:
    """Per song: one row per method (``{metric}_mean``, ``{metric}_std``, ``seeds``), then Δ % of the
    APR and PianoMime means when both are there. ``results`` holds one entry per (song, method, seed)."""
    rank = {m: i for i, m in enumerate(method_order())}
    ours, base = compared_pair()
    rows: list[dict[str, object]] = []
    for song in dict.fromkeys(r.song for r in results):
        methods = sorted({r.method for r in results if r.song == song}, key=lambda m: (rank.get(m, 99), m))
        means: dict[str, dict[str, float]] = {}
        for method in methods:
            runs = [r for r in results if r.song == song and r.method == method]
            row: dict[str, object] = {
                "song": song,
                "method": method,
                "label": method_label(method),
                "seeds": len(runs),
            }
            for m in TABLE_METRICS:
                mean, std = seed_stats([float(r.scores.get(m, math.nan)) for r in runs])
                row[f"{m}_mean"], row[f"{m}_std"] = mean, std
            means[method] = {m: float(row[f"{m}_mean"]) for m in TABLE_METRICS}  # type: ignore[arg-type]
            rows.append(row)
        if ours in means and base in means:
            delta: dict[str, object] = {
                "song": song,
                "method": DELTA_METHOD,
                "label": DELTA_LABEL,
                "seeds": "",
            }
            for m in TABLE_METRICS:
                delta[f"{m}_mean"] = delta_percent(means[ours][m], means[base][m])
                delta[f"{m}_std"] = ""
            rows.append(delta)
    return rows


def write_seed_csv(path: str | Path, results: Sequence[MethodResult]) -> Path:
    """The seed table as CSV (Δ rows: method ``delta_pct``, mean columns in percent)."""
    rows = seed_rows(results)
    columns = ["song", "method", "label", "seeds"] + [
        f"{m}_{s}" for m in TABLE_METRICS for s in ("mean", "std")
    ]
    return write_rows_csv(path, columns, rows)


def _cell(metric: str, mean: object, std: object, delta: bool) -> str:
    m = float(mean)  # type: ignore[arg-type]
    if math.isnan(m):
        return "–"
    if delta:
        return f"{m:+.1f}%"
    d = METRIC_DIGITS[metric]
    return f"{m:.{d}f} ± {float(std):.{d}f}"  # type: ignore[arg-type]


def seed_markdown(results: Sequence[MethodResult], title: str | None = None, note: str = "") -> str:
    """Song | Method | seeds | F1 | cPSI | BSE | FAC with mean ± std (sample std over seeds)."""
    lines = [f"# {title}", ""] if title else []
    lines += [
        "| Song | Method | seeds | " + " | ".join(METRIC_HEADERS[m] for m in TABLE_METRICS) + " |",
        "|---|---|---:|" + "---:|" * len(TABLE_METRICS),
    ]
    ours, base = (method_label(str(m)) for m in compared_pair())
    last = None
    for row in seed_rows(results):
        delta = row["method"] == DELTA_METHOD
        label = f"**{row['label']}**" if row["method"] == compared_pair()[0] else str(row["label"])
        cells = [f"`{row['song']}`" if row["song"] != last else "", label, str(row["seeds"])]
        cells += [_cell(m, row[f"{m}_mean"], row[f"{m}_std"], delta) for m in TABLE_METRICS]
        lines.append("| " + " | ".join(cells) + " |")
        last = row["song"]
    lines += [
        "",
        "Mean ± sample std over seeds of each run's deterministic evaluation (best-F1 checkpoint). F1: "
        "per-step key F1 (RoboPianist); cPSI, BSE, FAC: lower is better, mean of both hands. "
        f"Δ (%) = ({ours} − {base}) / {base} · 100 "
        "of the means.",
    ]
    if note:
        lines += ["", note]
    return "\n".join(lines) + "\n"
