"""APR features: FK heights equal MuJoCo's, normalisation/clipping known values, transitions, limits."""

from __future__ import annotations

import apr_hand.features as F
import mujoco
import numpy as np
import pytest
from apr_hand.limits import hand_joint_limits
from apr_hand.model import arm_qpos_addresses, hands_model
from apr_hand.spec import FEATURE_DIM, FEATURE_JOINTS, FINGERTIP_SITES, PREFIX, TRANSITION_DIM, WRIST_SITE


def test_contract_constants() -> None:
    assert (FEATURE_DIM, TRANSITION_DIM, len(FEATURE_JOINTS)) == (41, 82, 18)
    assert F.Z_SLICE.stop == FEATURE_DIM
    assert F.V_MAX > 0 and isinstance(F.FEATURE_VERSION, str)


@pytest.mark.parametrize("side", ["left", "right"])
def test_fingertip_heights_equal_mj_kinematics(side: str) -> None:
    model = hands_model()
    data = mujoco.MjData(model)
    lim = hand_joint_limits(side)
    q = np.random.default_rng(0).uniform(lim[:, 0], lim[:, 1], (40, 24))
    got = F.fingertip_heights(side, q)
    adr = arm_qpos_addresses(model, side)
    for i in range(len(q)):
        data.qpos[:] = model.qpos0
        data.qpos[adr[:3]] = [0.05, -0.1, 0.03]  # forearm slides: heights are relative to the wrist
        data.qpos[adr[3:]] = q[i]
        mujoco.mj_kinematics(model, data)
        tips = np.array([data.site(PREFIX[side] + s).xpos[2] for s in FINGERTIP_SITES])
        # tol[any-x86]: float64 FK, two implementations of ~10 transforms: ~1e-15 m ≪ 1e-12
        np.testing.assert_allclose(got[i], tips - data.site(PREFIX[side] + WRIST_SITE).xpos[2], atol=1e-12)


def test_feature_limits_come_from_the_mjcf() -> None:
    model = hands_model()
    for side in ("left", "right"):
        want = np.array([model.jnt_range[model.joint(PREFIX[side] + j).id] for j in FEATURE_JOINTS])
        np.testing.assert_array_equal(F.feature_joint_limits(side), want)
    np.testing.assert_array_equal(F.feature_joint_limits("left"), F.feature_joint_limits("right"))


def test_apr_features_known_values() -> None:
    lim = F.feature_joint_limits()
    q = np.stack([lim[:, 0], lim[:, 1], lim.mean(axis=1)])
    qdot = np.stack([np.full(18, 2 * F.V_MAX), np.full(18, -0.5 * F.V_MAX), np.zeros(18)])
    z = np.array([[0.05] * 5, [-0.3] * 5, [0.2, -0.1, 0.0, 0.01, -0.02]])
    phi = F.apr_features(q, qdot, z)
    assert phi.dtype == np.float32 and phi.shape == (3, 41)
    # tol[any-x86] (block): float32 features of exact limits/values: ≤ 1 ulp (6e-8) ≪ 1e-6
    np.testing.assert_allclose(phi[:, F.Q_SLICE], [[0] * 18, [1] * 18, [0.5] * 18], atol=1e-6)
    np.testing.assert_allclose(phi[:, F.QDOT_SLICE], [[1] * 18, [-0.5] * 18, [0] * 18], atol=1e-6)
    np.testing.assert_allclose(phi[:, F.Z_SLICE], [[0.5] * 5, [-1] * 5, [1, -1, 0, 0.1, -0.2]], atol=1e-6)
    with pytest.raises(ValueError, match="18"):
        F.apr_features(q[:, :17], qdot, z)


def test_hand_features_velocity_and_transitions() -> None:
    lim = hand_joint_limits("right")
    t = np.arange(30) * 0.05
    q24 = np.tile(lim.mean(axis=1), (30, 1))
    q24[:, F.FEATURE_JOINT_INDEX] += 0.2 * np.sin(2.0 * t)[:, None]
    phi = F.hand_features("right", q24, 0.05)
    assert phi.shape == (30, 41)
    # Backward differences of a sine: the analytic 0.4 cos(2t) half a step back, within O(dt^2);
    # the first frame has no predecessor and gets 0 (an episode's reset state is at rest).
    want = np.clip(0.4 * np.cos(2.0 * (t - 0.025)) / F.V_MAX, -1, 1)
    # tol[any-x86]: O(dt²) discretisation error of a backward difference, not round-off
    np.testing.assert_allclose(phi[1:, F.QDOT_SLICE], np.repeat(want[1:, None], 18, 1), atol=2e-4)
    np.testing.assert_array_equal(phi[0, F.QDOT_SLICE], 0.0)
    tr = F.transitions(phi)
    assert tr.shape == (29, 82) and tr.dtype == np.float32
    np.testing.assert_array_equal(tr[:, :41], phi[:-1])
    np.testing.assert_array_equal(tr[:, 41:], phi[1:])
    with pytest.raises(ValueError, match="41"):
        F.transitions(phi[:, :40])


def test_fingertip_heights_take_thousands_of_frames() -> None:
    """A few thousand frames in one call (a functional check of batching, not a timing assertion)."""
    out = F.fingertip_heights("left", np.zeros((5000, 24)))
    assert out.shape == (5000, 5) and np.isfinite(out).all()


def test_one_feature_stream_for_numpy_and_a_torch_batch() -> None:
    """The Warp env's batched Φ (torch, row resets) is the CPU env's Φ, bit for bit, per world:
    one stream, one expression (``write_features``), which ``apr_features`` (the dataset's) is too."""
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(1)
    lim = hand_joint_limits("right")
    q = lim[:, 0] + rng.random((6, 3, 2, 24)) * (lim[:, 1] - lim[:, 0])  # steps, worlds, hands
    heights = rng.normal(0.0, 0.08, (6, 3, 2, 5))
    batch = F.FeatureStream(0.05, like=torch.zeros(1, dtype=torch.float64))
    singles = [F.FeatureStream(0.05) for _ in range(3)]
    got = batch.reset(torch.from_numpy(q[0]), torch.from_numpy(heights[0]))
    want = [s.reset(q[0, w], heights[0, w]) for w, s in enumerate(singles)]
    np.testing.assert_array_equal(got.numpy(), np.stack(want))
    for t in range(1, 6):
        got = batch.push(torch.from_numpy(q[t]), torch.from_numpy(heights[t]))
        want = [s.push(q[t, w], heights[t, w]) for w, s in enumerate(singles)]
        assert got.dtype == torch.float32
        np.testing.assert_array_equal(got.numpy(), np.stack(want))
        if t == 3:  # world 2's episode ends: it restarts elsewhere, the others keep their history
            restart = q[0] + 0.01
            rows = torch.tensor([False, False, True])
            got = batch.reset(torch.from_numpy(restart), torch.from_numpy(heights[0]), rows)
            np.testing.assert_array_equal(got.numpy()[2], singles[2].reset(restart[2], heights[0, 2]))
            np.testing.assert_array_equal(got.numpy()[2][:, F.QDOT_SLICE], 0.0)
    q18 = q[5, 0][:, F.FEATURE_JOINT_INDEX]
    v18 = (q[5, 0] - q[4, 0])[:, F.FEATURE_JOINT_INDEX] / 0.05
    np.testing.assert_array_equal(F.apr_features(q18, v18, heights[5, 0]), want[0])
