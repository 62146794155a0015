"""Tests of apr_learning.eval.task_metrics: RoboPianist's per-step F1, note-onset F1, sustain P/R."""

from __future__ import annotations

import numpy as np
import pytest
from apr_learning.eval.task_metrics import (
    MetricInputError,
    global_key_f1,
    note_f1,
    onsets_from_roll,
    per_step_prf,
    sustain_precision_recall,
    task_f1,
    task_scores,
)


def _roll(t: int, on: dict[int, list[int]]) -> np.ndarray:
    r = np.zeros((t, 88), dtype=bool)
    for step, keys in on.items():
        r[step, keys] = True
    return r


def test_perfect_play_scores_one():
    goals = _roll(5, {0: [10], 1: [10, 12], 3: [40]})
    s = task_f1(goals, goals)
    assert (s.precision, s.recall, s.f1) == (1.0, 1.0, 1.0)


def test_zero_division_conventions_per_step():
    # step 0: silent & should be silent → P=R=F=1; step 1: pressed nothing, goal 1 key → P=1, R=0, F=0;
    # step 2: pressed 1 wrong key, no goal → P=0, R=1, F=0.
    pred = _roll(3, {2: [5]})
    goal = _roll(3, {1: [7]})
    p, r, f = per_step_prf(pred, goal)
    np.testing.assert_array_equal(p, [1, 1, 0])
    np.testing.assert_array_equal(r, [1, 0, 1])
    np.testing.assert_array_equal(f, [1, 0, 0])
    s = task_f1(pred, goal)
    # tol[any-x86] (block): ratios of small counts in float64; rel 1e-6 ≫ ulp
    assert s.precision == pytest.approx(2 / 3) and s.recall == pytest.approx(2 / 3)
    assert s.f1 == pytest.approx(1 / 3)  # the mean of per-step F1, not the F1 of mean P and R


def test_hand_computed_step():
    # 3 goal keys, 2 of them pressed plus 2 wrong ones: TP=2, FP=2, FN=1.
    pred = _roll(1, {0: [1, 2, 50, 60]})
    goal = _roll(1, {0: [1, 2, 3]})
    s = task_f1(pred, goal)
    # tol[any-x86] (block): ratios of small counts in float64; rel 1e-6 ≫ ulp
    assert s.precision == pytest.approx(0.5)
    assert s.recall == pytest.approx(2 / 3)
    assert s.f1 == pytest.approx(2 * 0.5 * (2 / 3) / (0.5 + 2 / 3))


def test_f1_equals_harmonic_mean_when_defined():
    rng = np.random.default_rng(0)
    pred = rng.random((50, 88)) < 0.05
    goal = rng.random((50, 88)) < 0.05
    p, r, f = per_step_prf(pred, goal)
    ok = (p + r) > 0
    hm = np.where(ok, 2 * p * r / np.where(ok, p + r, 1), 0)
    both_empty = ~pred.any(1) & ~goal.any(1)
    # tol[any-x86]: ratios of small counts, two float64 formulas: ~1 ulp ≪ rtol 1e-7
    np.testing.assert_allclose(f[~both_empty], hm[~both_empty])


def test_global_f1_pools_counts():
    pred = _roll(2, {0: [1], 1: [2, 3]})
    goal = _roll(2, {0: [1], 1: [2]})
    s = global_key_f1(pred, goal)  # TP=2, FP=1, FN=0
    # tol[any-x86]: ratios of small counts in float64; rel 1e-6 ≫ ulp
    assert s.precision == pytest.approx(2 / 3) and s.recall == 1.0 and s.f1 == pytest.approx(0.8)


def test_onsets_and_note_f1_tolerance():
    goal = _roll(10, {1: [30], 2: [30], 5: [30], 6: [40]})  # key 30: onsets at steps 1 and 5
    ons = onsets_from_roll(goal, 0.05)
    assert [k for k, _ in ons] == [30, 30, 40]
    # tol[any-x86]: step · 0.05 in float64: ≤ 1 ulp ≪ rtol 1e-7
    np.testing.assert_allclose([t for _, t in ons], [0.05, 0.25, 0.30])
    late = _roll(10, {3: [30], 7: [30], 9: [41]})  # 2 steps late on key 30, key 41 is wrong
    ons_p, ons_g = onsets_from_roll(late, 0.05), onsets_from_roll(goal, 0.05)
    s = note_f1(ons_p, ons_g, tolerance=0.1)
    # tol[any-x86]: ratios of small counts in float64; rel 1e-6 ≫ ulp
    assert s.precision == pytest.approx(2 / 3) and s.recall == pytest.approx(2 / 3)
    strict = note_f1(ons_p, ons_g, tolerance=0.05)
    assert strict.f1 == 0.0
    assert note_f1([], [], 0.1).f1 == 1.0


def test_note_matching_is_one_to_one():
    # one played onset cannot satisfy two goal onsets of the same key
    s = note_f1([(5, 0.10)], [(5, 0.05), (5, 0.15)], tolerance=0.1)
    assert s.precision == 1.0 and s.recall == 0.5


def test_sustain_precision_recall():
    s = sustain_precision_recall(np.array([0, 1, 1, 1, 0]), np.array([0, 0, 1, 1, 1]))
    # tol[any-x86]: ratios of small counts in float64; rel 1e-6 ≫ ulp
    assert s.precision == pytest.approx(2 / 3) and s.recall == pytest.approx(2 / 3)
    assert sustain_precision_recall(np.zeros(4), np.zeros(4)).f1 == 1.0


def test_task_scores_keys_and_bad_input():
    goal = _roll(4, {1: [3]})
    out = task_scores(goal, goal, 0.05, np.zeros(4), np.zeros(4))
    assert out["f1"] == 1.0 and out["note_f1"] == 1.0 and out["sustain_f1"] == 1.0
    with pytest.raises(MetricInputError, match="same shape"):
        task_f1(goal, goal[:2])
    with pytest.raises(MetricInputError, match=r"\(T, 88\)"):
        task_scores(goal[:, :10], goal[:, :10], 0.05)
