"""GAE against hand-computed cases."""

import pytest
import torch
from apr_learning.rl.gae import compute_gae


def test_gae_hand_computed_single_env():
    r = torch.tensor([[1.0], [0.0], [2.0]])
    v = torch.tensor([[0.5], [1.0], [-1.0]])
    d = torch.zeros(3, 1)
    nv = torch.tensor([3.0])
    g, lam = 0.9, 0.8
    # δ by hand: δ2 = 2 + .9*3 - (-1) = 5.7; δ1 = 0 + .9*(-1) - 1 = -1.9; δ0 = 1 + .9*1 - .5 = 1.4
    a2 = 5.7
    a1 = -1.9 + 0.72 * a2
    a0 = 1.4 + 0.72 * a1
    adv, ret = compute_gae(r, v, d, nv, g, lam)
    # tol[any-x86] (block): float32 elementwise ops round the same on any CPU; ~5e-7 from the float64 sums
    assert adv[:, 0].tolist() == pytest.approx([a0, a1, a2], abs=1e-6)
    assert ret[:, 0].tolist() == pytest.approx([a0 + 0.5, a1 + 1.0, a2 - 1.0], abs=1e-6)


def test_gae_done_cuts_bootstrap_and_trace():
    r = torch.tensor([[1.0, 1.0], [1.0, 1.0]])
    v = torch.tensor([[0.0, 0.0], [0.0, 0.0]])
    d = torch.tensor([[1.0, 0.0], [0.0, 0.0]])  # env 0 episode ends at t=0
    nv = torch.tensor([10.0, 10.0])
    adv, _ = compute_gae(r, v, d, nv, 0.5, 1.0)
    # env 0: t=0 sees no future; t=1 bootstraps 10. env 1: plain discounted sum.
    # tol[any-x86] (block): exact in float32 (small integers and halves)
    assert adv[0, 0].item() == pytest.approx(1.0)
    assert adv[1, 0].item() == pytest.approx(1.0 + 0.5 * 10)
    assert adv[1, 1].item() == pytest.approx(6.0)
    assert adv[0, 1].item() == pytest.approx(1.0 + 0.5 * 6.0)


def test_gae_lambda_one_is_monte_carlo_and_lambda_zero_is_td():
    torch.manual_seed(0)
    r, v = torch.randn(6, 3), torch.randn(6, 3)
    d, nv = torch.zeros(6, 3), torch.randn(3)
    g = 0.97
    adv1, ret1 = compute_gae(r, v, d, nv, g, 1.0)
    mc = torch.zeros(6, 3)
    acc = nv.clone()
    for t in reversed(range(6)):
        acc = r[t] + g * acc
        mc[t] = acc
    # tol[any-x86]: float32 over 6 steps of O(1) values: ~1e-6 ≪ 1e-5
    assert torch.allclose(ret1, mc, atol=1e-5)
    adv0, _ = compute_gae(r, v, d, nv, g, 0.0)
    nxt = torch.cat([v[1:], nv[None]], 0)
    # tol[any-x86]: float32 elementwise ops round the same on any CPU; one step: ≤ 2 ulp
    assert torch.allclose(adv0, r + g * nxt - v, atol=1e-6)


def test_gae_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match="shapes differ"):
        compute_gae(torch.zeros(3, 2), torch.zeros(3, 1), torch.zeros(3, 2), torch.zeros(2), 0.9, 0.9)
