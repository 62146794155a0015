"""The paper's Table III (F1, cPSI, BSE, FAC per song and method, Δ % of APR vs PianoMime) as CSV/Markdown."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

from apr_learning.methods import method_label as registered_label
from apr_learning.methods import method_names, method_with_role

TABLE_METRICS: Final[tuple[str, ...]] = ("f1", "cpsi", "bse", "fac")
METRIC_HEADERS: Final[dict[str, str]] = {"f1": "F1", "cpsi": "cPSI", "bse": "BSE", "fac": "FAC"}
METRIC_DIGITS: Final[dict[str, int]] = {"f1": 3, "cpsi": 4, "bse": 4, "fac": 4}  # as printed in the paper
IK_PRIOR: Final[str] = "ik_prior"
"""The row of the IK prior alone (not a trained method)."""
DELTA_LABEL: Final[str] = "Δ (%)"
DELTA_METHOD: Final[str] = "delta_pct"


def method_label(method: str) -> str:
    """A row's label: the registered method's (``apr_learning.methods``), "IK prior", or the name."""
    return "IK prior" if method == IK_PRIOR else registered_label(method)


def method_order() -> tuple[str, ...]:
    """Rows within a song: the IK prior, then the methods in registration order (task, pianomime,
    apr, then your own: the paper's baseline first, then ours, then Δ)."""
    return (IK_PRIOR, *method_names())


def compared_pair() -> tuple[str | None, str | None]:
    """(ours, baseline) of the Δ % row: the methods registered with those roles."""
    return method_with_role("ours"), method_with_role("baseline")


# Extra CSV columns, written when present in a result's scores.
EXTRA_COLUMNS: Final[tuple[str, ...]] = (
    "precision",
    "recall",
    "global_f1",
    "note_precision",
    "note_recall",
    "note_f1",
    "sustain_precision",
    "sustain_recall",
    "return_task",
    "num_steps",
)


@dataclass
class MethodResult:
    """One (song, method) evaluation: its scores (the keys of ``metrics.score_rollout``)."""

    song: str
    method: str
    scores: dict[str, float]
    label: str = ""
    checkpoint: str = ""
    extra: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.label:
            self.label = method_label(self.method)


def delta_percent(ours: float, baseline: float) -> float:
    """Table III's Δ (%) = (ours − baseline) / baseline · 100 (NaN when the baseline is 0)."""
    if baseline == 0 or not math.isfinite(baseline) or not math.isfinite(ours):
        return math.nan
    return (ours - baseline) / abs(baseline) * 100.0


def _sorted(results: Sequence[MethodResult]) -> list[MethodResult]:
    rank = {m: i for i, m in enumerate(method_order())}
    songs = list(dict.fromkeys(r.song for r in results))  # first-seen song order
    return sorted(results, key=lambda r: (songs.index(r.song), rank.get(r.method, len(rank)), r.label))


def table_rows(results: Sequence[MethodResult]) -> list[dict[str, object]]:
    """Rows of Table III: per song, one row per method then (if APR and PianoMime are both there)
    the Δ % row. Each row: song, method, label, checkpoint, the four metrics (+ extras)."""
    rows: list[dict[str, object]] = []
    ordered = _sorted(results)
    for song in dict.fromkeys(r.song for r in ordered):
        song_rows = [r for r in ordered if r.song == song]
        for r in song_rows:
            row: dict[str, object] = {
                "song": song,
                "method": r.method,
                "label": r.label,
                "checkpoint": r.checkpoint,
            }
            row.update({m: r.scores.get(m, math.nan) for m in TABLE_METRICS})
            row.update({c: r.scores[c] for c in EXTRA_COLUMNS if c in r.scores})
            rows.append(row)
        ours_name, base_name = compared_pair()
        ours = [r for r in song_rows if r.method == ours_name]
        base = [r for r in song_rows if r.method == base_name]
        if ours and base:
            row = {"song": song, "method": DELTA_METHOD, "label": DELTA_LABEL, "checkpoint": ""}
            row.update(
                {
                    m: delta_percent(ours[0].scores.get(m, math.nan), base[0].scores.get(m, math.nan))
                    for m in TABLE_METRICS
                }
            )
            rows.append(row)
    return rows


def write_csv(path: str | Path, results: Sequence[MethodResult]) -> Path:
    """Table III as CSV (Δ rows have method ``delta_pct``, values in percent)."""
    rows = table_rows(results)
    columns = ["song", "method", "label", "checkpoint", *TABLE_METRICS]
    columns += [c for c in EXTRA_COLUMNS if any(c in r for r in rows)]
    return write_rows_csv(path, columns, rows)


def write_rows_csv(path: str | Path, columns: Sequence[str], rows: Sequence[dict[str, object]]) -> Path:
    """Rows (dicts) as CSV with ``columns`` in that order, missing cells empty; folders made."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(columns), restval="")
        writer.writeheader()
        writer.writerows(rows)
    return path


def _fmt(metric: str, value: object, delta: bool) -> str:
    v = float(value)  # type: ignore[arg-type]
    if math.isnan(v):
        return "–"
    return f"{v:+.1f}%" if delta else f"{v:.{METRIC_DIGITS[metric]}f}"


def markdown_table(results: Sequence[MethodResult]) -> str:
    """Table III in Markdown: Song | Method | F1 | cPSI | BSE | FAC (the song named on its first row)."""
    head = "| Song | Method | " + " | ".join(METRIC_HEADERS[m] for m in TABLE_METRICS) + " |"
    sep = "|---|---|" + "---:|" * len(TABLE_METRICS)
    lines = [head, sep]
    last_song = None
    rows = table_rows(results)
    for row in rows:
        song = str(row["song"])
        delta = row["method"] == DELTA_METHOD
        label = f"**{row['label']}**" if row["method"] == compared_pair()[0] else str(row["label"])
        cells = [f"`{song}`" if song != last_song else "", label]
        cells += [_fmt(m, row[m], delta) for m in TABLE_METRICS]
        lines.append("| " + " | ".join(cells) + " |")
        last_song = song
    lines.append("")
    lines.append(
        "F1: per-step key F1 (RoboPianist's definition); cPSI, BSE, FAC: lower is better, mean of both hands."
    )
    if any(r["method"] == DELTA_METHOD for r in rows):
        ours, base = (method_label(str(m)) for m in compared_pair())
        lines.append(f"Δ (%) = ({ours} − {base}) / {base} · 100.")
    return "\n".join(lines) + "\n"


def write_markdown(path: str | Path, results: Sequence[MethodResult], title: str | None = None) -> Path:
    """Write :func:`markdown_table` (with an optional ``# title`` line) to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = markdown_table(results)
    path.write_text((f"# {title}\n\n" if title else "") + text)
    return path
