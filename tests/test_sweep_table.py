"""sweep_table: rows per variant run, the changed config fields, Δ against the baseline, D's state."""

from __future__ import annotations

import json

import pytest
from apr_learning.eval.sweep_table import main
from apr_learning.rl.config import make_config, save_config
from apr_learning.rl.tb import Logger


def _run(root, variant, method, scores, diag=None, **overrides):
    run_dir = root / variant / "runs" / "stan" / method / "seed1"
    cfg = make_config("cpu", song="stan", method=method, reference="ref.npz", **overrides)
    save_config(cfg, run_dir)
    (run_dir / "eval_best.json").write_text(json.dumps({"scores": scores}))
    if diag is not None:
        logger = Logger(run_dir / "tb")
        logger.log(diag, 100)
        logger.writer.add_text("apr_diag/tells", "q_THJ3(t): 1.50, q_LFJ1(t): 0.90", 100)
        logger.close()


def _scores(f1, cpsi, bse, fac):
    return {"f1": f1, "cpsi": cpsi, "bse": bse, "fac": fac}


def test_sweep_table_rows_deltas_and_diagnostics(tmp_path, capsys):
    diag = {"apr_diag/accuracy": 0.9, "charts/reward_style": 0.4}
    _run(tmp_path, "default", "apr", _scores(0.5, 0.30, 0.40, 0.60), diag)
    _run(tmp_path, "default", "pianomime", _scores(0.55, 0.31, 0.41, 0.70))
    _run(tmp_path, "w_style_2", "apr", _scores(0.45, 0.28, 0.35, 0.50), diag, w_style=2.0)
    assert main([str(tmp_path), "--baseline", "default"]) == 0
    text = (tmp_path / "sweep.md").read_text()
    lines = [line for line in text.splitlines() if line.startswith("| w_style_2")]
    assert len(lines) == 1
    row = lines[0]
    assert "w_style=2.0" in row and "0.450 (-0.050)" in row and "0.3500 (-0.0500)" in row
    assert "0.90" in row and "q_THJ3(t), q_LFJ1(t)" in row
    assert "| default | pianomime | 1 | (paper defaults) |" in text
    csv_text = (tmp_path / "sweep.csv").read_text().splitlines()
    assert csv_text[0].startswith("variant,method,seed,change,f1,d_f1")
    assert len(csv_text) == 4
    assert "Over seeds" not in text  # one seed each


def test_sweep_table_summarises_seeds(tmp_path):
    for seed, f1 in ((1, 0.5), (2, 0.7)):
        run_dir = tmp_path / "default" / "runs" / "stan" / "apr" / f"seed{seed}"
        save_config(make_config("cpu", song="stan", method="apr", reference="r.npz", seed=seed), run_dir)
        (run_dir / "eval_best.json").write_text(json.dumps({"scores": _scores(f1, 0.3, 0.4, 0.6)}))
    assert main([str(tmp_path)]) == 0
    text = (tmp_path / "sweep.md").read_text()
    assert "| default | apr | 1,2 | 0.6000 ± 0.1414 | 0.3000 ± 0.0000 |" in text


def test_sweep_table_without_runs_says_what_to_do(tmp_path):
    with pytest.raises(SystemExit, match="run the sweep first"):
        main([str(tmp_path)])
