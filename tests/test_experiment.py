"""The experiment grid: a smoke grid (2 methods × 2 seeds) is killed with kill -9 mid-way, resumed
by re-running the same command without redoing finished runs, and ends in a mean ± std table."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from apr_learning.eval.plots import mean_std_over_seeds
from apr_learning.eval.seed_tables import seed_markdown, seed_rows, seed_stats
from apr_learning.eval.tables import MethodResult
from apr_learning.run_spec import RunSpec, grid, run_status
from conftest import REPO

SONG = "twinkle_two_hands"


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "ref.npz"
    subprocess.run(
        [sys.executable, "-m", "apr_learning.dataset", str(REPO / "bags" / "synthetic_reference"),
         "-o", str(out)],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    return out


def _cmd(out: Path, reference: Path) -> list[str]:
    return [sys.executable, "-m", "apr_learning.experiment", "--song", SONG, "--methods", "apr", "pianomime",
            "--seeds", "2", "--preset", "smoke", "--iterations", "4", "--reference", str(reference),
            "--out", str(out), "--jobs", "1", "--eval-max-steps", "32", "--num-workers", "1"]  # fmt: skip


def test_grid_survives_kill_9_and_resumes_without_redoing_finished_runs(tmp_path, reference):
    out = tmp_path / "grid"
    specs = grid([SONG], ["apr", "pianomime"], [1, 2])
    first, second = specs[0].run_dir(out), specs[1].run_dir(out)
    proc = subprocess.Popen(_cmd(out, reference), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 400
        while time.monotonic() < deadline and proc.poll() is None:  # first run done, second mid-way
            if run_status(first) == "done" and run_status(second) == "partial":
                break
            time.sleep(0.2)
        assert run_status(first) == "done" and run_status(second) == "partial", proc.stdout.read().decode()
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the grid and its training: no chance to clean up
        proc.wait(timeout=30)
    done_mtime = (first / "policy.pt").stat().st_mtime_ns
    res = subprocess.run(_cmd(out, reference), capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert f"done already: {first}" in res.stdout
    assert f"resuming {SONG}/apr/seed1" not in res.stdout and "resuming" in res.stdout
    assert (first / "policy.pt").stat().st_mtime_ns == done_mtime  # not retrained
    assert all(run_status(s.run_dir(out)) == "done" for s in specs)
    rows = list(csv.DictReader(open(out / SONG / "table.csv")))
    by_method = {r["method"]: r for r in rows}
    assert {"ik_prior", "apr", "pianomime", "delta_pct"} <= set(by_method)
    assert by_method["apr"]["seeds"] == "2" and by_method["pianomime"]["seeds"] == "2"
    for m in ("apr", "pianomime"):
        assert 0.0 <= float(by_method[m]["f1_mean"]) <= 1.0 and float(by_method[m]["cpsi_std"]) >= 0.0
    assert " ± " in (out / SONG / "table.md").read_text()
    assert (out / SONG / "learning_curves.png").stat().st_size > 10_000
    from apr_sim.media.render import video_frame_count

    assert video_frame_count(out / SONG / "posture_side_by_side.mp4") == 32  # both 32-step episodes
    assert len(list((out / SONG / "stills").glob("posture_step*.png"))) >= 1


def test_seed_table_statistics():
    mk = lambda m, s, f1, cpsi: MethodResult(SONG, m, {"f1": f1, "cpsi": cpsi, "bse": 0.1, "fac": 1.0})  # noqa: E731
    results = [mk("pianomime", 1, 0.6, 0.4), mk("pianomime", 2, 0.8, 0.2), mk("apr", 1, 0.7, 0.1)]
    rows = {r["method"]: r for r in seed_rows(results)}
    # tol[any-x86] (block): float64 means/stds of a few exact decimals; approx rel 1e-6 ≫ ulp
    assert rows["pianomime"]["f1_mean"] == pytest.approx(0.7)
    assert rows["pianomime"]["f1_std"] == pytest.approx(np.std([0.6, 0.8], ddof=1))
    assert rows["apr"]["f1_std"] == 0.0 and rows["apr"]["seeds"] == 1
    assert rows["delta_pct"]["cpsi_mean"] == pytest.approx((0.1 - 0.3) / 0.3 * 100)
    assert "0.7000 ± 0.1414" not in seed_markdown(results)  # F1 has 3 digits
    assert "0.700 ± 0.141" in seed_markdown(results)
    assert np.isnan(seed_stats([float("nan")])[0])


def test_curve_band_uses_common_iterations():
    a = (np.array([0, 5, 10]), np.array([0.0, 1.0, 2.0]))
    b = (np.array([0, 5]), np.array([2.0, 3.0]))
    x, mean, std = mean_std_over_seeds([a, b])
    np.testing.assert_array_equal(x, [0, 5])
    # tol[any-x86] (block): float64 of exact small values; rtol 1e-7 ≫ ulp
    np.testing.assert_allclose(mean, [1.0, 2.0])
    np.testing.assert_allclose(std, [np.sqrt(2), np.sqrt(2)])


def test_bad_cli_flags_name_the_fix(tmp_path):
    res = subprocess.run([sys.executable, "-m", "apr_learning.experiment", "--song", SONG, "--methods", "apr",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)  # fmt: skip
    assert res.returncode == 2 and "--reference" in res.stderr
    assert RunSpec("stan", "apr", 3).run_dir(tmp_path) == tmp_path / "runs" / "stan" / "apr" / "seed3"
