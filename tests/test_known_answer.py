"""Known-answer references for the APR machinery: the prior's own rollout and a reachable offset of
it. At test size: the files, the offset's direction, the discriminator (the real LSGAN + GP update)
telling only the offset apart, and the summary over a real (smoke) APR run and its evaluation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from apr_hand.features import Q_SLICE
from apr_hand.spec import FEATURE_JOINTS
from apr_learning.dataset.build import DatasetError, load_reference
from apr_learning.dataset.rollout_reference import build_rollout_reference, parse_offsets
from apr_learning.rl.apr import apr_update
from apr_learning.rl.disc_diagnostics import discriminator_diagnostics, split_holdout
from apr_learning.rl.discriminator import Discriminator
from apr_learning.rl.replay import ReplayBuffer

SONG = "c_major_scale"
STEPS = 200
OFFSET = {f"A_{f}J3": 1.0 for f in ("FF", "MF", "RF", "LF")} | {
    f"A_{f}J0": -1.0 for f in ("FF", "MF", "RF", "LF")
}


@pytest.fixture(scope="module")
def references(tmp_path_factory):
    from apr_learning.dataset.build import save_dataset

    out = tmp_path_factory.mktemp("known_answer")
    refs = {
        "prior": build_rollout_reference(SONG, None, {}, [0], STEPS),
        "prior_again": build_rollout_reference(SONG, None, {}, [1], STEPS),
        "offset": build_rollout_reference(SONG, None, OFFSET, [0], STEPS),
    }
    paths = {}
    for name, ds in refs.items():
        paths[name] = out / f"reference_{name}.npz"
        save_dataset(ds, paths[name])
    return out, paths


def test_the_files_are_references_and_the_offset_moves_the_posture_its_way(references):
    _, paths = references
    prior, meta = load_reference(paths["prior"])
    offset, meta_off = load_reference(paths["offset"])
    assert prior.shape == (2 * STEPS, 82) and meta["synthetic"] and "IK prior" in meta["source"]
    assert meta_off["rollout"]["offsets"] == OFFSET
    q_prior, q_off = prior[:, Q_SLICE].mean(0), offset[:, Q_SLICE].mean(0)
    for f in ("FF", "MF", "RF", "LF"):  # MCP flexed, DIP extended by the residual
        assert q_off[FEATURE_JOINTS.index(f"{f}J3")] > q_prior[FEATURE_JOINTS.index(f"{f}J3")] + 0.02
        assert q_off[FEATURE_JOINTS.index(f"{f}J1")] < q_prior[FEATURE_JOINTS.index(f"{f}J1")] - 0.02


def test_parse_offsets_names_the_problem():
    assert parse_offsets(["A_THJ3=-0.5"]) == {"A_THJ3": -0.5}
    for bad in ("A_THJ3", "A_NOPE=1", "A_THJ3=2", "A_THJ3=x"):
        with pytest.raises(DatasetError, match="ACTUATOR=VALUE"):
            parse_offsets([bad])


def _train_d(expert: np.ndarray, policy: np.ndarray, seed: int = 0) -> float:
    """Held-out accuracy of a D trained (real apr_update) on ``expert`` vs ``policy`` transitions."""
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    train, held = split_holdout(torch.as_tensor(expert), 0.2, gen)
    disc = Discriminator(hidden=(256, 128))
    disc.set_input_normalization(train.mean(0), train.std(0))
    opt = torch.optim.Adam(disc.parameters(), lr=1e-4)
    replay = ReplayBuffer(len(policy), 82)
    replay.add(torch.as_tensor(policy))
    for _ in range(30):
        apr_update(disc, opt, train, replay, updates=10, batch_size=128, w_gp=5.0, generator=gen)
    scalars, _ = discriminator_diagnostics(disc, held, torch.as_tensor(policy))
    return scalars["accuracy"]


def test_d_tells_the_offset_from_the_prior_but_not_the_prior_from_itself(references):
    _, paths = references
    prior = load_reference(paths["prior"])[0]
    again = load_reference(paths["prior_again"])[0]
    offset = load_reference(paths["offset"])[0]
    same = _train_d(prior, again)
    moved = _train_d(offset, prior)
    assert same < 0.7, same  # the prior against itself (another reset seed): near chance
    assert moved > 0.85, moved  # the reachable offset: clearly apart at the start


def test_summary_over_a_real_apr_run(references, tmp_path):
    from apr_learning.eval import known_answer
    from apr_learning.experiment import evaluate_run
    from apr_learning.rl.config import make_config
    from apr_learning.rl.train import train
    from apr_learning.run_spec import RunSpec

    out = tmp_path / "ka"
    src, paths = references
    out.mkdir()
    for name in ("prior", "offset"):
        (out / f"reference_{name}.npz").write_bytes(paths[name].read_bytes())
    spec = RunSpec(SONG, "apr", 1)
    run_dir = spec.run_dir(out / "offset")
    cfg = make_config("smoke", song=SONG, method="apr", reference=str(out / "reference_offset.npz"),
                      num_workers=1, eval_every=1)  # fmt: skip
    train(cfg, run_dir, progress=False)
    evaluate_run(spec, out / "offset", None, None)
    assert (run_dir / "eval" / "rollouts" / "best.npz").is_file()
    assert known_answer.main([str(out)]) == 0
    summary = (out / "summary.md").read_text()
    row = next(line for line in summary.splitlines() if line.startswith("| offset | seed1"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert "→" in cells[2] and "→" in cells[5]  # D accuracy first → last, q̄ SMD start → end
    start, end = (float(x) for x in cells[5].split("→"))
    assert start > 0.3 and np.isfinite(end)  # the offset's targets start apart
    assert "q_FFJ1" in summary and "synthetic" in summary and SONG in summary  # the offset extends DIPs
    _separation_over_the_same_run(out, run_dir)


def _separation_over_the_same_run(out, run_dir):
    """``apr_learning.eval.separation`` on that grid: D's first → last row, every Φ dim, and SMD = 0
    exactly when the reference is Φ of the very episode it scores."""
    import csv
    import json

    from apr_learning.dataset.build import Dataset, save_dataset
    from apr_learning.eval import separation
    from apr_learning.rl.disc_diagnostics import PHI_NAMES

    grid, song_dir = out / "offset", out / "offset" / SONG
    report = out / "report.json"
    report.write_text(json.dumps({"dimensions": [{"name": "q_FFJ1", "unreachable": True}]}))
    args = [str(grid), "--reference", str(out / "reference_offset.npz"), "--report", str(report)]
    assert separation.main(args) == 0
    md = (song_dir / "separation.md").read_text()
    assert "| 1 |" in md and "→" in md and "synthetic" in md  # seed 1's D row, first → last
    with open(song_dir / "separation.csv") as f:
        rows = list(csv.DictReader(f))
    assert sorted(r["dim"] for r in rows) == sorted(PHI_NAMES)
    assert {r["dim"] for r in rows if r["unreachable"] == "True"} == {"q_FFJ1"}
    smd = [abs(float(r["apr_smd"])) for r in rows]
    assert smd == sorted(smd, reverse=True) and max(smd) > 0.1
    # Reference = Φ of the run's own best episode (every frame a s_t): every SMD is 0.
    phi = separation.episode_phi(run_dir / "eval" / "rollouts" / "best.npz")
    own, n = out / "own.npz", len(phi)
    meta = load_reference(out / "reference_offset.npz")[1]
    save_dataset(Dataset(np.concatenate([phi, phi], axis=1), np.zeros(n, int), np.zeros(n, int), meta), own)
    smd = separation.grid_smd(grid, SONG, separation.load_reference_phi(own)[0])
    # tol[any-x86]: the same float32 Φ on both sides: SMD is 0 up to an ulp over the sd
    np.testing.assert_allclose(smd["apr"][1], 0.0, atol=1e-4)
    assert separation.main([str(grid), "--reference", str(own), "--report", str(out / "missing.json")]) == 2
