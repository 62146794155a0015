"""Tests of the evaluation outputs that need no simulator: Table III (CSV/Markdown), TB curves, plots."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from apr_learning.eval.plots import plot_learning_curves
from apr_learning.eval.tables import MethodResult, delta_percent, markdown_table, table_rows, write_csv
from apr_learning.eval.tb_reader import read_scalars

PAPER_STAN = {  # the paper's Table III, Stan
    "pianomime": {"f1": 0.982, "cpsi": 0.3513, "bse": 0.3924, "fac": 1.4066},
    "apr": {"f1": 0.968, "cpsi": 0.2906, "bse": 0.1457, "fac": 1.3527},
}
PAPER_STAN_DELTA = {"f1": -1.4, "cpsi": -17.3, "bse": -62.9, "fac": -3.8}


def _results() -> list[MethodResult]:
    return [
        MethodResult("stan", "apr", dict(PAPER_STAN["apr"], note_f1=0.9, num_steps=10)),
        MethodResult("stan", "pianomime", dict(PAPER_STAN["pianomime"], note_f1=0.95, num_steps=10)),
        MethodResult("twinkle", "pianomime", {"f1": 0.5, "cpsi": 0.2, "bse": 0.1, "fac": 0.4}),
    ]


def test_delta_reproduces_paper_row():
    for m, expected in PAPER_STAN_DELTA.items():
        got = delta_percent(PAPER_STAN["apr"][m], PAPER_STAN["pianomime"][m])
        assert round(got, 1) == expected
    assert math.isnan(delta_percent(1.0, 0.0))


def test_table_layout_rows_and_order():
    rows = table_rows(_results())
    assert [(r["song"], r["method"]) for r in rows] == [
        ("stan", "pianomime"),
        ("stan", "apr"),
        ("stan", "delta_pct"),
        ("twinkle", "pianomime"),  # no APR row for this song → no Δ row
    ]
    assert round(rows[2]["bse"], 1) == -62.9


def test_markdown_and_csv(tmp_path: Path):
    md = markdown_table(_results())
    lines = md.splitlines()
    assert lines[0] == "| Song | Method | F1 | cPSI | BSE | FAC |"
    assert "| `stan` | PianoMime | 0.982 | 0.3513 | 0.3924 | 1.4066 |" in lines
    assert "|  | **Ours (APR)** | 0.968 | 0.2906 | 0.1457 | 1.3527 |" in lines
    assert "|  | Δ (%) | -1.4% | -17.3% | -62.9% | -3.8% |" in lines
    assert "Δ (%) =" in md and "Δ (%) =" not in markdown_table(_results()[2:])  # footnote only with a Δ row
    path = write_csv(tmp_path / "t.csv", _results())
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 and rows[0]["label"] == "PianoMime"
    # tol[any-x86]: a decimal string parsed back; exact to 1 ulp
    assert float(rows[1]["cpsi"]) == pytest.approx(0.2906) and rows[1]["note_f1"] == "0.9"
    assert rows[3]["note_f1"] == ""


def _write_tb(run_dir: Path, f1: list[float], style: list[float] | None) -> None:
    """Curves written with the trainer's own logger and tag names."""
    from apr_learning.rl.tb import Logger

    log = Logger(run_dir / "tb")
    for i, v in enumerate(f1):
        scalars = {"charts/f1_train": v, "losses/other": 0.0}
        if style is not None:
            scalars["charts/reward_style"] = style[i]
        log.log(scalars, i)
    log.close()


def test_tb_reader_and_plot(tmp_path: Path):
    _write_tb(tmp_path / "apr", [0.1, 0.3, 0.6, 0.8], [0.2, 0.4, 0.5, 0.6])
    _write_tb(tmp_path / "pm", [0.2, 0.4, 0.7], None)
    tags = ["charts/f1_train", "charts/reward_style"]
    apr = read_scalars(tmp_path / "apr", tags)
    pm = read_scalars(tmp_path / "pm", tags)
    np.testing.assert_array_equal(apr["charts/f1_train"][0], [0, 1, 2, 3])
    # tol[any-x86]: float32 TensorBoard storage: ≤ 6e-8 relative ≪ 1e-6
    np.testing.assert_allclose(apr["charts/reward_style"][1], [0.2, 0.4, 0.5, 0.6], rtol=1e-6)
    assert "charts/reward_style" not in pm
    assert read_scalars(tmp_path / "missing", tags) == {}
    png = plot_learning_curves(
        {"Ours (APR)": apr, "PianoMime": pm},
        {"f1": ("charts/f1_eval", "charts/f1_train"), "style_reward": ("charts/reward_style",)},
        tmp_path / "curves.png",
        title="stan",
    )
    import matplotlib.image as mpimg

    img = mpimg.imread(png)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 400
    assert img[..., :3].std() > 0.05  # not a blank canvas
