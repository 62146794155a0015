"""reference_report: the SMD / reach math, and the whole command on known answers (a reference that
is the IK prior's own rollout, and the same with one dimension moved out of reach)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from apr_hand.features import FEATURE_VERSION
from apr_hand.spec import (
    ACTION_DIM,
    ACTUATORS,
    FEATURE_JOINTS,
    NUM_ACTUATORS_PER_HAND,
    TENDON_ACTUATOR_JOINTS,
)
from apr_learning.dataset.build import Dataset, save_dataset
from apr_learning.dataset.rollout_reference import offset_residual
from apr_learning.eval import reference_report as rr
from apr_learning.rl.disc_diagnostics import PHI_NAMES

SONG = "c_major_scale"
STEPS = 24


def test_smd_is_signed_and_scale_free():
    rng = np.random.default_rng(0)
    ref = rng.normal(0.0, 1.0, (4000, 3))
    prior = ref + np.array([2.0, -1.0, 0.0])  # shifted copies: same sd
    smd = rr.standardised_mean_difference(prior, ref)
    # tol[any-x86]: float64 means/sds of 4000 samples: ~1e-14 ≪ 1e-9
    np.testing.assert_allclose(smd, np.array([2.0, -1.0, 0.0]) / ref.std(0), atol=1e-9)  # equal sds
    # tol[any-x86]: float64 means/sds of 4000 samples: ~1e-14 ≪ 1e-9
    np.testing.assert_allclose(rr.standardised_mean_difference(prior * 10, ref * 10), smd, atol=1e-9)


def test_reach_gap_is_zero_inside_and_the_distance_outside():
    means = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])  # reachable span [0, 1] in every dimension
    gap = rr.reach_gap(np.array([0.5, 1.5, -2.0]), means, np.array([1.0, 0.5, 2.0]))
    np.testing.assert_allclose(gap, [0.0, 1.0, 1.0])  # tol[any-x86]: float64 of exact halves: exact


def test_dimension_stats_flags_only_what_no_probe_reaches():
    rng = np.random.default_rng(1)
    prior = rng.normal(0.0, 1.0, (5000, 3))
    ref = prior + np.array([0.0, 1.5, 4.0])
    probes = {"a +1": np.array([0.0, 1.6, 0.5]), "a -1": np.array([0.0, -0.2, -0.5])}
    stats = rr.dimension_stats(ref, prior, probes, flag_sd=1.0, names=["x", "y", "z"])
    assert [s.unreachable for s in stats] == [False, False, True]
    assert stats[1].best_probe == "a +1" and stats[1].gap_sd == 0.0
    # tol[any-x86]: sample statistics of 5000 seeded draws: ±0.1 is statistical, not round-off
    assert stats[2].gap_sd == pytest.approx(3.5, abs=0.1) and stats[0].best_probe == "prior"


def test_every_feature_joint_has_its_own_probe_actuator():
    actuators = rr.feature_joint_actuators()
    assert len(actuators) == len(set(actuators)) and actuators[-1] == rr.FOREARM_HEIGHT
    for joint in FEATURE_JOINTS:
        moved_by = [a for a in actuators if a == f"A_{joint}" or joint in TENDON_ACTUATOR_JOINTS.get(a, ())]
        assert len(moved_by) == 1, joint


def test_probe_residual_sets_one_actuator_on_both_hands():
    base = np.linspace(-0.5, 0.5, ACTION_DIM).astype(np.float32)
    out = offset_residual(base, {"A_THJ3": -1.0})
    k = ACTUATORS.index("A_THJ3")
    changed = np.flatnonzero(out != base)
    assert changed.tolist() == [k, NUM_ACTUATORS_PER_HAND + k] and np.all(out[changed] == -1.0)
    assert base[k] != -1.0  # the input is untouched


def _write_reference(path, phi: np.ndarray) -> None:
    transitions = np.concatenate([phi[:-1], phi[1:]], axis=1).astype(np.float32)
    n = len(transitions)
    meta = {"feature_version": FEATURE_VERSION, "synthetic": True, "source": "test: the IK prior's Φ"}
    save_dataset(Dataset(transitions, np.zeros(n, np.int64), np.zeros(n, np.int64), meta), path)


@pytest.fixture(scope="module")
def prior_phi():
    from apr_sim.env.piano_env import PianoEnv

    env = PianoEnv(SONG)
    return rr.play_probe(env, "prior", env.prior_residual, seed=0, max_steps=STEPS).phi


def test_reference_equal_to_the_prior_is_reachable_everywhere(tmp_path, prior_phi):
    ref = tmp_path / "prior.npz"
    _write_reference(ref, prior_phi)
    out = tmp_path / "report"
    code = rr.main([str(ref), "--song", SONG, "--max-steps", str(STEPS), "--out", str(out), "--no-probes"])
    assert code == 0
    doc = json.loads((out / "reference_report.json").read_text())
    dims = doc["dimensions"]
    assert [d["name"] for d in dims] == list(PHI_NAMES)
    # Φ(s_t) of the reference is the prior's Φ but its last frame: SMD ≈ 0, no gap, nothing flagged.
    assert max(abs(d["smd"]) for d in dims) < 0.25
    assert not any(d["unreachable"] for d in dims)
    assert (out / "reference_distributions.png").stat().st_size > 10_000
    assert "0 of 41" in (out / "reference_report.md").read_text()


def test_a_dimension_moved_far_away_is_flagged_and_the_probes_run(tmp_path, prior_phi):
    phi = prior_phi.copy()
    thj3 = PHI_NAMES.index("q_THJ3")
    phi[:, thj3] += 6.0 * phi[:, thj3].std() + 0.5  # beyond anything a ±1 residual does in 24 steps
    ref = tmp_path / "moved.npz"
    _write_reference(ref, phi)
    out = tmp_path / "report"
    assert rr.main([str(ref), "--song", SONG, "--max-steps", str(STEPS), "--out", str(out)]) == 0
    doc = json.loads((out / "reference_report.json").read_text())
    flagged = [d["name"] for d in doc["dimensions"] if d["unreachable"]]
    assert flagged == ["q_THJ3"]
    assert len(doc["rollouts"]) == 1 + 2 * len(rr.feature_joint_actuators())
    assert all(0.0 <= s["f1"] <= 1.0 for s in doc["rollouts"].values())


def test_bad_inputs_give_clear_errors(tmp_path, capsys):
    assert rr.main([str(tmp_path / "nope.npz"), "--song", SONG]) == 2
    assert "no such" in capsys.readouterr().err
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not an npz")
    assert rr.main([str(junk), "--song", SONG]) == 2
    assert "not a reference dataset" in capsys.readouterr().err
    good = tmp_path / "good.npz"
    _write_reference(good, np.zeros((5, 41)))
    assert rr.main([str(good), "--song", "no_such_song_anywhere"]) == 2
    assert "unknown song" in capsys.readouterr().err
