"""THJ4/THJ3 split of the thumb retargeter: the thumb segments after the hub do not move, the
least-strain split is the constrained optimum, a Shadow-posed thumb is recovered up to the split,
and the split keeps the bundled clip's frames off THJ3's limit (the overflow split piles them up)."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
from apr_hand.limits import hand_joint_limits
from apr_hand.model import arm_qpos_addresses, hands_model
from apr_hand.spec import FOREARM_JOINTS, HAND_JOINTS, PREFIX
from apr_learning.dataset.build import DatasetError, build_dataset
from apr_learning.dataset.limit_audit import audit_bags
from apr_retarget.errors import RetargetInputError
from apr_retarget.retarget import StreamRetargeter, retarget
from apr_retarget.thumb import THUMB_SPLITS, least_strain_split, split_hub_elevation
from retarget_helpers import random_shadow_pose, shadow_skeleton

J = {n: i for i, n in enumerate(HAND_JOINTS)}
THJ4, THJ3 = J["THJ4"], J["THJ3"]
LIMITS = hand_joint_limits("right")
BUNDLED_BAG = Path(__file__).resolve().parents[1] / "bags" / "synthetic_reference"


def _strain(q4, q3):
    (lo4, hi4), (lo3, hi3) = LIMITS[THJ4], LIMITS[THJ3]
    return ((q4 - (lo4 + hi4) / 2) / ((hi4 - lo4) / 2)) ** 2 + (
        (q3 - (lo3 + hi3) / 2) / ((hi3 - lo3) / 2)
    ) ** 2


def test_least_strain_split_is_the_box_constrained_optimum():
    totals = np.linspace(LIMITS[THJ4, 0] + LIMITS[THJ3, 0], LIMITS[THJ4, 1] + LIMITS[THJ3, 1], 301)
    q = least_strain_split(totals, LIMITS[THJ4], LIMITS[THJ3])
    # tol[any-x86]: float64 split of O(1) totals: a few ulp ≪ 1e-12
    np.testing.assert_allclose(q.sum(1), totals, atol=1e-12)
    assert np.all(q[:, 0] >= LIMITS[THJ4, 0] - 1e-12) and np.all(q[:, 0] <= LIMITS[THJ4, 1] + 1e-12)
    assert np.all(np.abs(q[:, 1]) <= LIMITS[THJ3, 1] + 1e-12)
    for total, (q4, q3) in zip(totals, q, strict=True):  # no feasible split on a fine grid does better
        grid = np.linspace(*LIMITS[THJ3], 2001)
        grid = grid[(total - grid >= LIMITS[THJ4, 0]) & (total - grid <= LIMITS[THJ4, 1])]
        assert _strain(q4, q3) <= _strain(total - grid, grid).min() + 1e-9
    # Past both ranges together THJ3 sits at the nearer limit, THJ4 takes the rest (the final clamp stops it).
    lo, hi = LIMITS[THJ4, 0] + LIMITS[THJ3, 0], LIMITS[THJ4, 1] + LIMITS[THJ3, 1]
    past = np.array([lo - 0.3, lo - 1e-9, hi + 1e-9, hi + 0.3])
    beyond = least_strain_split(past, LIMITS[THJ4], LIMITS[THJ3])
    # tol[any-x86]: past both ranges THJ3 is set to its limit; 1e-8 ≫ the 1e-9 overshoot cases
    np.testing.assert_allclose(beyond[:, 1], LIMITS[THJ3, [0, 0, 1, 1]], atol=1e-8)
    # tol[any-x86]: float64 split of O(1) totals: a few ulp ≪ 1e-12
    np.testing.assert_allclose(beyond.sum(1), past, atol=1e-12)
    # Inside THJ4's range THJ3 takes h3²/(h3²+h4²) ≈ 11 % of the distance from the centres: never its limit.
    mid = (totals > LIMITS[THJ3, 1]) & (totals < LIMITS[THJ4, 1] - LIMITS[THJ3, 1])
    assert np.abs(q[mid, 1]).max() < 0.5 * LIMITS[THJ3, 1]


def _segment_frames(side: str, q24: np.ndarray) -> dict[str, np.ndarray]:
    model = hands_model((side,))
    data = mujoco.MjData(model)
    adr = arm_qpos_addresses(model, side)[len(FOREARM_JOINTS) :]
    out = {}
    for body in ("thproximal", "thmiddle", "thdistal"):
        mats = []
        for q in q24:
            data.qpos[adr] = q
            mujoco.mj_kinematics(model, data)
            mats.append(data.xmat[model.body(PREFIX[side] + body).id].reshape(3, 3).copy())
        out[body] = np.stack(mats)
    return out


@pytest.mark.parametrize("side", ["left", "right"])
def test_every_split_leaves_the_thumb_segments_after_the_hub_where_they_were(side):
    rng = np.random.default_rng(3)
    # overflow keeps the direction-matched hub angle wherever it is inside THJ3's range: each split
    # below then shares out the same sum.
    q = retarget(
        shadow_skeleton(side, random_shadow_pose(rng, 40)), side, clamp=False, thumb_split="overflow"
    )
    thumb = [J[j] for j in ("THJ5", "THJ4", "THJ3", "THJ2", "THJ1")]
    limits = hand_joint_limits(side)
    frames = {}
    for split in THUMB_SPLITS:
        qs = q.copy()
        qs[:, thumb] = split_hub_elevation(q[:, thumb], limits[THJ4], limits[THJ3], split)
        frames[split] = _segment_frames(side, qs)
    a, b = frames["overflow"], frames["least_strain"]
    for body in ("thmiddle", "thdistal"):
        # tol[any-x86]: parallel hub axes: the same sum gives the same rotation; float64 FK ~1e-15 ≪ 1e-9
        np.testing.assert_allclose(a[body], b[body], atol=1e-9)
    # tol[any-x86]: a lower bound: the two splits differ by ~0.1 rad, ≫ 1e-3
    assert np.abs(a["thproximal"] - b["thproximal"]).max() > 1e-3  # the split itself is not a no-op


@pytest.mark.parametrize("side", ["left", "right"])
def test_a_shadow_posed_thumb_is_recovered_up_to_the_split(side):
    rng = np.random.default_rng(4)
    q_true = random_shadow_pose(rng, 80)
    q_true[0, [J["WRJ2"], J["WRJ1"]]] = 0.0
    q = retarget(shadow_skeleton(side, q_true), side, attenuation=1.0, thumb_split="least_strain")
    others = [k for k in range(len(HAND_JOINTS)) if k not in (THJ4, THJ3)]
    # tol[any-x86]: float64 geometry: ~1e-12 ≪ 1e-6
    np.testing.assert_allclose(q[:, others], q_true[:, others], atol=1e-6)
    total = q_true[:, THJ4] + q_true[:, THJ3]
    # tol[any-x86]: float64 geometry: ~1e-12 ≪ 1e-6
    np.testing.assert_allclose(q[:, THJ4] + q[:, THJ3], total, atol=1e-6)
    limits = hand_joint_limits(side)
    # tol[any-x86]: float64 geometry: ~1e-12 ≪ 1e-6
    np.testing.assert_allclose(
        q[:, [THJ4, THJ3]], least_strain_split(total, limits[THJ4], limits[THJ3]), atol=1e-6
    )


def test_stream_and_batch_agree_and_bad_splits_are_refused():
    rng = np.random.default_rng(5)
    pos = shadow_skeleton("right", random_shadow_pose(rng, 6))
    stream = StreamRetargeter("right", thumb_split="least_strain")
    # tol[any-x86]: the same float64 ops per frame and batched: a few ulp ≪ 1e-12
    np.testing.assert_allclose(
        np.stack([stream(p) for p in pos]), retarget(pos, "right", thumb_split="least_strain"), atol=1e-12
    )
    with pytest.raises(RetargetInputError, match="least_strain"):
        retarget(pos, "right", thumb_split="halves")
    with pytest.raises(RetargetInputError, match="overflow"):
        StreamRetargeter("left", thumb_split="")
    with pytest.raises(DatasetError, match="thumb split"):
        build_dataset([BUNDLED_BAG], thumb_split="halves")


def test_the_bundled_clip_piles_on_thj3_only_under_the_overflow_split():
    rows = {(r.side, r.joint, r.split): r for r in audit_bags([BUNDLED_BAG])}
    for side in ("left", "right"):
        assert rows[(side, "THJ3", "overflow")].at_upper > 0.3  # measured 46-49 %
        assert rows[(side, "THJ3", "least_strain")].at_limit < 0.02  # only past both joints' ranges
        for joint in HAND_JOINTS:  # no other joint piles up under either split
            for split in THUMB_SPLITS:
                r = rows.get((side, joint, split))
                if r is not None and joint != "THJ3":
                    assert r.at_limit < 0.05, (side, joint, split, r)
    ds = build_dataset([BUNDLED_BAG], thumb_split="overflow")
    assert ds.metadata["thumb_split"] == "overflow"
    assert build_dataset([BUNDLED_BAG]).metadata["thumb_split"] == "least_strain"  # the default
