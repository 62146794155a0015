"""Task reward terms r_key, r_sustain, r_forearm (RoboPianist's definitions) on hand-made situations."""

from __future__ import annotations

import numpy as np
import pytest
from apr_sim.env.reward import (
    FOREARM_REWARD,
    KEY_CLOSE_ENOUGH,
    TOLERANCE_MARGIN,
    VALUE_AT_MARGIN,
    forearm_reward,
    gaussian_tolerance,
    key_press_reward,
    sustain_reward,
    task_reward,
)


def test_tolerance_known_values():
    assert gaussian_tolerance(0.0) == 1.0
    assert gaussian_tolerance(KEY_CLOSE_ENOUGH) == 1.0
    # At the margin (measured from the bound) the Gaussian equals value_at_margin.
    # tol[any-x86] (block): float64 exp/log of constants (≤ 4 ulp even with SVML); rel 1e-6 ≫ that
    assert gaussian_tolerance(KEY_CLOSE_ENOUGH + TOLERANCE_MARGIN) == pytest.approx(VALUE_AT_MARGIN)
    assert gaussian_tolerance(-TOLERANCE_MARGIN) == pytest.approx(VALUE_AT_MARGIN)
    x = np.linspace(KEY_CLOSE_ENOUGH, 2.0, 50)
    assert np.all(np.diff(gaussian_tolerance(x)) < 0)  # strictly decreasing outside the bounds


def test_one_tolerance_for_floats_arrays_and_tensors():
    """The CPU env (floats, float64 arrays), the Warp env and PianoMime's tracking (torch tensors)
    call one definition: the same expression gives the same numbers, dtype and device kept."""
    import torch

    x = np.array([-1.0, -0.3, 0.0, 0.02, KEY_CLOSE_ENOUGH, 0.3, 1.0, 2.5])
    as_array = gaussian_tolerance(x)
    as_floats = [gaussian_tolerance(float(v)) for v in x]
    as_tensor = gaussian_tolerance(torch.from_numpy(x))
    assert as_array.dtype == np.float64 and isinstance(as_floats[0], float)
    assert as_tensor.dtype == torch.float64 and as_array.tolist() == as_floats == as_tensor.tolist()
    f32 = gaussian_tolerance(torch.from_numpy(x).float())
    assert f32.dtype == torch.float32
    # tol[any-x86]: float32 of the same expression: ≤ a few float32 ulp (1e-7 relative) ≪ 1e-6
    assert np.allclose(f32.numpy(), as_array, rtol=1e-6, atol=1e-7)
    # other bounds, margin and value at the margin (PianoMime: tol(d, (0, 0.01), 0.05), 0.1 at margin)
    d = np.array([0.0, 0.01, 0.06, 0.2])
    got = gaussian_tolerance(d, (0.0, 0.01), 0.05)
    assert got[:2].tolist() == [1.0, 1.0] and np.all(np.diff(got[1:]) < 0)
    # tol[any-x86]: float64 exp of a constant (≤ 4 ulp); rel 1e-6 ≫ that
    assert got[2] == pytest.approx(0.1)
    # tol[any-x86]: float64 exp of a constant (≤ 4 ulp); rel 1e-6 ≫ that
    assert gaussian_tolerance(0.06, (0.0, 0.01), 0.05, value_at_margin=0.5) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="margin"):
        gaussian_tolerance(d, (0.0, 0.0), 0.0)


def test_the_terms_are_one_definition_for_one_env_and_a_batch():
    """The CPU env calls the terms on one env, the Warp env on a batch of tensors: same numbers."""
    import torch

    rng = np.random.default_rng(1)
    goal = rng.random((64, 88)) < 0.05
    goal[:4] = False  # no target: only the false-positive half
    state, active = rng.random((64, 88)), rng.random((64, 88)) < 0.03
    one = [key_press_reward(g, s, a) for g, s, a in zip(goal, state, active, strict=True)]
    batch = key_press_reward(torch.from_numpy(goal), torch.from_numpy(state), torch.from_numpy(active))
    assert isinstance(one[0], float) and batch.dtype == torch.float64
    # the song tables' precomputed divisor (targets, 1 where none) gives the very same floats
    divisor = goal.sum(-1) + (goal.sum(-1) == 0)
    rows = zip(goal, state, active, divisor, strict=True)
    assert [key_press_reward(g, s, a, d) for g, s, a, d in rows] == one
    assert torch.equal(
        key_press_reward(torch.from_numpy(goal), torch.from_numpy(state), torch.from_numpy(active),
                         torch.from_numpy(divisor)), batch)  # fmt: skip
    # tol[any-x86]: torch's and numpy's sums of the same 88 float64 terms differ in order: ≤ a few ulp
    np.testing.assert_allclose(batch.numpy(), one, rtol=1e-14, atol=0)
    pedal, want = np.array([0.0, 1.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0, 1.0])
    sustain = sustain_reward(torch.from_numpy(want), torch.from_numpy(pedal))
    assert sustain.tolist() == [sustain_reward(float(w), float(p)) for w, p in zip(want, pedal, strict=True)]
    collide = torch.tensor([True, False])
    assert (
        forearm_reward(collide).tolist()
        == [forearm_reward(True), forearm_reward(False)]
        == [0.0, FOREARM_REWARD]
    )


def _keys(*on: int) -> np.ndarray:
    out = np.zeros(88, dtype=bool)
    out[list(on)] = True
    return out


def test_all_target_keys_pressed_no_wrong_key_gives_one():
    goal = _keys(39, 43)
    # tol[any-x86]: float64 of 0/1 inputs: exact
    assert key_press_reward(goal, goal.astype(float), goal) == pytest.approx(1.0)


def test_wrong_key_loses_the_false_positive_half():
    goal = _keys(39)
    active = _keys(39, 40)
    # tol[any-x86]: float64 of 0/1 inputs: exact
    assert key_press_reward(goal, active.astype(float), active) == pytest.approx(0.5)


def test_target_key_not_pressed():
    goal = _keys(39)
    none = np.zeros(88, dtype=bool)
    r = key_press_reward(goal, np.zeros(88), none)
    # 0.5 · tolerance(1 − 0) + 0.5 (no false positive)
    # tol[any-x86]: float64 exp of a constant (≤ 4 ulp); rel 1e-6 ≫ that
    assert r == pytest.approx(0.5 + 0.5 * float(gaussian_tolerance(1.0)))
    half = np.zeros(88)
    half[39] = 0.5
    assert r < key_press_reward(goal, half, none) < 1.0  # deeper is better


def test_silent_step_pays_only_no_false_positive():
    none = np.zeros(88, dtype=bool)
    # tol[any-x86]: float64 of 0/1 inputs: exact
    assert key_press_reward(none, np.zeros(88), none) == pytest.approx(0.5)
    assert key_press_reward(none, np.zeros(88), _keys(3)) == 0.0


def test_sustain_and_forearm_terms():
    assert sustain_reward(1.0, 1.0) == 1.0
    assert sustain_reward(0.0, 0.0) == 1.0
    # tol[any-x86]: float64 exp of a constant (≤ 4 ulp); rel 1e-6 ≫ that
    assert sustain_reward(1.0, 0.0) == pytest.approx(float(gaussian_tolerance(1.0)))
    assert forearm_reward(False) == FOREARM_REWARD and forearm_reward(True) == 0.0
    # tol[any-x86]: exact in float64
    assert task_reward({"key": 1.0, "sustain": 0.25, "forearm": 0.5}) == pytest.approx(1.75)
