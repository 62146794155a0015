"""`make demo`'s pipeline at smoke size: capture → bag → dataset → apr + pianomime runs → evaluation."""

from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
from apr_learning.dataset.build import load_reference
from conftest import REPO


def test_demo_pipeline_smoke(tmp_path, pianomime_dir):
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "demo.py"), "--preset", "smoke", "--out", str(out),
         "--songs-dir", str(pianomime_dir), "--no-video", "--capture-speed", "4"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    # The capture step recorded a fresh bag through the bridge.
    assert any((out / "capture").glob("*/metadata.yaml"))
    # The bundled 18.7 s reference gives the paper's 746 transitions (373 per hand).
    transitions, meta = load_reference(out / "reference.npz")
    assert transitions.shape == (746, 82) and np.isfinite(transitions).all()
    for method in ("apr", "pianomime"):
        assert (out / "runs" / method / "policy.pt").is_file()
    rows = list(csv.DictReader(open(out / "evaluation" / "table.csv")))
    methods = {r["method"] for r in rows}
    assert {"apr", "pianomime"} <= methods, rows
    for r in rows:
        if r["method"] in ("apr", "pianomime"):
            assert 0.0 <= float(r["f1"]) <= 1.0 and float(r["cpsi"]) >= 0.0
    assert (out / "evaluation" / "table.md").read_text().count("|") > 10
    assert "outputs" in proc.stdout and str(out / "evaluation") in proc.stdout
