"""Tests of apr_learning.eval.naturalness: the paper's cPSI, BSE and FAC on hand-made trajectories."""

from __future__ import annotations

import numpy as np
import pytest
from apr_hand.spec import FEATURE_JOINTS, HAND_JOINTS, LONG_FINGER_JOINTS
from apr_learning.eval.naturalness import (
    MetricInputError,
    bse,
    cpsi,
    fac,
    feature_joint_ranges,
    hand_to_feature_joints,
    naturalness_from_hand_joints,
    naturalness_scores,
)

IDX = {n: i for i, n in enumerate(FEATURE_JOINTS)}


def _q(t: int = 1, **angles: float) -> np.ndarray:
    q = np.zeros((t, 18))
    for name, v in angles.items():
        q[:, IDX[name]] = v
    return q


def test_cpsi_mid_range_is_zero_and_limits_are_one():
    lo, hi = feature_joint_ranges("right")
    mid = np.tile((lo + hi) / 2, (7, 1))
    # tol[any-x86] (block): z ~1e-16 at mid-range, squared ≪ 1e-15; the rest rel 1e-6 ≫ ulp
    assert cpsi(mid, lo, hi) == pytest.approx(0.0, abs=1e-15)
    assert cpsi(np.tile(lo, (3, 1)), lo, hi) == pytest.approx(1.0)
    assert cpsi(np.tile(hi, (3, 1)), lo, hi) == pytest.approx(1.0)


def test_cpsi_hand_computed():
    lo, hi = np.zeros(18), np.full(18, 2.0)
    q = np.ones((2, 18))
    q[0, 0] = 2.0  # z = 1 for one joint at t=0; z = 0 elsewhere
    q[1, 5] = 0.5  # z = -0.5
    # tol[any-x86]: float64 of exact halves and quarters; rel 1e-6 ≫ ulp
    assert cpsi(q, lo, hi) == pytest.approx((1.0 + 0.25) / 36)
    with pytest.raises(MetricInputError, match="hi > lo"):
        cpsi(q, hi, lo)


def test_bse_zero_on_synergy_and_hand_computed():
    rng = np.random.default_rng(1)
    q = rng.uniform(0, 1.5, (20, 18))
    for _mcp, pip, dip in LONG_FINGER_JOINTS.values():
        q[:, IDX[dip]] = 2 / 3 * q[:, IDX[pip]]
    assert bse(q) == pytest.approx(0.0, abs=1e-15)  # tol[any-x86]: DIP − ⅔·PIP is ~1e-16, squared ≪ 1e-15
    # one finger, one step: DIP 0.3 with PIP 0.9 → error 0.3 - 0.6 = -0.3; 2 steps x 4 fingers
    q = _q(2, FFJ2=0.9, FFJ1=0.3)
    # tol[any-x86]: float64 of exact small values; rel 1e-6 ≫ ulp
    assert bse(q) == pytest.approx(2 * 0.09 / 8)
    # only long-finger PIP/DIP matter: thumb and wrist are ignored
    assert bse(_q(1, THJ1=1.0, WRJ1=0.4, FFJ3=1.2)) == 0.0


def test_fac_zero_on_linear_arc_and_hand_computed():
    # linear joint profile (MCP, PIP, DIP) = (a, a + d, a + 2d): MCP - 2 PIP + DIP = 0, all >= 0
    angles = {}
    for i, (mcp, pip, dip) in enumerate(LONG_FINGER_JOINTS.values()):
        a, d = 0.1 * i, 0.2
        angles.update({mcp: a, pip: a + d, dip: a + 2 * d})
    # tol[any-x86] (block): the Laplacian of a linear arc is ~1e-16, squared ≪ 1e-15; rel 1e-6 ≫ ulp below
    assert fac(_q(3, **angles)) == pytest.approx(0.0, abs=1e-15)
    # MCP hyperextended -0.2, PIP 0.4, DIP 0.2: Laplacian -0.2 - 0.8 + 0.2 = -0.8 → 0.64; penalty 0.1·0.04
    q = _q(1, FFJ3=-0.2, FFJ2=0.4, FFJ1=0.2)
    assert fac(q) == pytest.approx((0.64 + 0.1 * 0.04) / 4)
    assert fac(q, lam=0.0) == pytest.approx(0.64 / 4)


def test_fac_hyperextension_penalty_only_for_negative_angles():
    # a linear arc through negative angles: Laplacian 0, penalty 0.1·(0.3² + 0.1²) for that finger
    q = _q(1, MFJ3=-0.3, MFJ2=-0.1, MFJ1=0.1)
    # tol[any-x86]: float64 of exact small values; rel 1e-6 ≫ ulp
    assert fac(q) == pytest.approx(0.1 * (0.09 + 0.01) / 4)


def test_metrics_are_means_over_time():
    a, b = _q(1, FFJ2=0.9, FFJ1=0.0), _q(1, RFJ3=0.5)
    both = np.vstack([a, b, b, a])
    for m in (bse, fac):
        # tol[any-x86]: float64 means of a few values; rel 1e-6 ≫ ulp
        assert m(both) == pytest.approx((m(a) + m(b)) / 2)


def test_hands_average_and_symmetry():
    rng = np.random.default_rng(2)
    lo, hi = feature_joint_ranges("left")
    q = rng.uniform(lo, hi, (30, 18))
    left_only = naturalness_scores({"left": q})
    both_same = naturalness_scores({"left": q, "right": q})
    lo_r, hi_r = feature_joint_ranges("right")
    # tol[any-x86]: both hands' ranges are the same MJCF literals
    if np.allclose(lo, lo_r) and np.allclose(hi, hi_r):
        for m in ("cpsi", "bse", "fac"):
            # tol[any-x86] (block): float64 means over 30 steps; rel 1e-6 ≫ reordering
            assert both_same[m] == pytest.approx(left_only[m])
            assert both_same[f"left_{m}"] == pytest.approx(both_same[f"right_{m}"])
    q2 = rng.uniform(lo_r, hi_r, (30, 18))
    swapped = naturalness_scores({"left": q2, "right": q})
    straight = naturalness_scores({"left": q, "right": q2})
    for m in ("bse", "fac"):  # limit-free metrics: swapping the hands' trajectories changes nothing
        # tol[any-x86] (block): float64 means over 30 steps; rel 1e-6 ≫ reordering
        assert swapped[m] == pytest.approx(straight[m])
        assert straight[m] == pytest.approx((straight[f"left_{m}"] + straight[f"right_{m}"]) / 2)


def test_rollout_layout_and_errors():
    hj = np.zeros((4, 2, 24))
    hj[:, 1, HAND_JOINTS.index("FFJ2")] = 0.9  # right index PIP bent, DIP straight
    q18 = hand_to_feature_joints(hj)
    assert q18.shape == (4, 2, 18) and q18[0, 1, IDX["FFJ2"]] == 0.9
    s = naturalness_from_hand_joints(hj)
    # tol[any-x86] (block): float64 of exact small values; rel 1e-6 ≫ ulp
    assert s["left_bse"] == 0.0 and s["right_bse"] == pytest.approx(0.36 / 4)
    assert s["bse"] == pytest.approx(0.36 / 8)
    with pytest.raises(MetricInputError, match="HAND_JOINTS"):
        bse(np.zeros((3, 24)))
    with pytest.raises(MetricInputError, match="NaN"):
        fac(np.full((2, 18), np.nan))
    with pytest.raises(MetricInputError, match=r"\(T, 2, 24\)"):
        naturalness_from_hand_joints(np.zeros((4, 24)))


def test_limits_come_from_the_mjcf_model():
    from apr_hand.model import hands_model
    from apr_hand.spec import prefixed

    model = hands_model()
    for side in ("left", "right"):
        lo, hi = feature_joint_ranges(side)
        ids = [model.joint(n).id for n in prefixed(side, FEATURE_JOINTS)]
        np.testing.assert_array_equal(lo, model.jnt_range[ids, 0])
        np.testing.assert_array_equal(hi, model.jnt_range[ids, 1])
        assert np.all(hi > lo)
