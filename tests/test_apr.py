"""APR math against direct computation: LSGAN + GP, GP gradient by finite differences, rewards."""

import pytest
import torch
from apr_learning.rl.apr import (
    apr_update,
    combined_style_reward,
    discriminator_loss,
    gradient_penalty,
    input_gradient,
    lsgan_loss,
    rollout_style_rewards,
    style_reward,
    total_reward,
)
from apr_learning.rl.discriminator import Discriminator
from apr_learning.rl.replay import ReplayBuffer


def small_disc(seed=0, dtype=torch.float64):
    torch.manual_seed(seed)
    return Discriminator(hidden=(32, 16)).to(dtype)


def test_lsgan_loss_direct():
    de, dp = torch.tensor([1.0, 0.0, 2.0]), torch.tensor([-1.0, 1.0])
    # tol[any-x86]: float32 of exact small values; approx rel 1e-6 ≫ ulp
    assert lsgan_loss(de, dp).item() == pytest.approx((0 + 1 + 1) / 3 + (0 + 4) / 2)


def test_discriminator_loss_equals_direct_computation():
    d = small_disc()
    e, p = torch.rand(7, 82, dtype=torch.float64), torch.rand(9, 82, dtype=torch.float64)
    w_gp = 3.0
    loss, terms = discriminator_loss(d, e, p, w_gp)
    # direct: per-sample input gradients one by one through autograd on a fresh graph
    grads = []
    for i in range(e.shape[0]):
        xi = e[i : i + 1].clone().requires_grad_(True)
        (g,) = torch.autograd.grad(d(xi).sum(), xi)
        grads.append(g[0])
    gp = w_gp / 2 * torch.stack(grads).pow(2).sum(1).mean()
    direct = ((d(e) - 1) ** 2).mean() + ((d(p) + 1) ** 2).mean() + gp
    # tol[any-x86] (block): float64, ~1e3 ops reordered: round-off ~1e-13 ≪ rel 1e-10
    assert loss.item() == pytest.approx(direct.item(), rel=1e-10)
    assert terms["gp"].item() == pytest.approx(gp.item(), rel=1e-10)
    assert terms["d_expert"].item() == pytest.approx(d(e).mean().item(), rel=1e-10)


def test_gp_gradient_matches_finite_differences_wrt_input():
    d = small_disc(1)
    x = torch.rand(4, 82, dtype=torch.float64)
    _, grad = input_gradient(d, x)
    eps = 1e-6
    fd = torch.zeros_like(x)
    with torch.no_grad():
        for j in range(82):
            dx = torch.zeros_like(x)
            dx[:, j] = eps
            fd[:, j] = (d(x + dx) - d(x - dx)) / (2 * eps)
    # tol[any-x86]: central FD at eps 1e-6: error ~1e-10 (round-off/eps) ≪ 1e-7
    assert torch.allclose(grad, fd, atol=1e-7)
    # and the penalty itself by finite differences of the FD gradient norm
    gp = gradient_penalty(grad, 2.0)
    # tol[any-x86]: float64; FD error ~1e-10 ≪ rel 1e-6
    assert gp.item() == pytest.approx((fd.pow(2).sum(1).mean()).item(), rel=1e-6)


def test_gp_trains_d_through_double_backward():
    torch.manual_seed(2)
    d = Discriminator(hidden=(6, 4)).double()
    x = torch.rand(3, 82, dtype=torch.float64)

    def gp_of_params(*params):
        # GP as a function of the first layer's weight (autograd.gradcheck of the double backward)
        w = params[0]
        xx = x.clone().requires_grad_(True)
        h = torch.relu(xx @ w.T + d.net[0].bias)
        out = d.net[2:](h).squeeze(-1)
        (g,) = torch.autograd.grad(out.sum(), xx, create_graph=True)
        return gradient_penalty(g, 1.0)

    w = d.net[0].weight.detach().clone().requires_grad_(True)
    # tol[any-x86]: float64 gradcheck; FD error ~1e-10 ≪ 1e-5
    assert torch.autograd.gradcheck(gp_of_params, (w,), eps=1e-6, atol=1e-5)


def test_style_reward_formula():
    d = torch.tensor([1.0, 0.0, -1.0, 3.0, 0.5])
    lam = 0.25
    expected = [1.0, 0.75, 0.0, 0.0, 1 - 0.25 * 0.25]
    # tol[any-x86]: float32 of short exact expressions; rel 1e-6 ≫ ulp
    assert style_reward(d, lam).tolist() == pytest.approx(expected)
    assert (style_reward(torch.randn(1000) * 5, 0.7) >= 0).all()
    assert (style_reward(torch.randn(1000) * 5, 0.7) <= 1).all()
    hands = torch.tensor([[1.0, -1.0], [0.0, 0.0]])
    # tol[any-x86]: exact in float32
    assert combined_style_reward(hands, lam).tolist() == pytest.approx([0.5, 0.75])
    with pytest.raises(ValueError, match="2 hands"):
        combined_style_reward(torch.zeros(3, 3), lam)


def test_total_reward():
    # tol[any-x86]: float32 of one multiply-add; rel 1e-6 ≫ ulp
    assert total_reward(torch.tensor([1.0]), torch.tensor([0.5]), 2.0, 0.4).item() == pytest.approx(2.2)


def test_apr_update_separates_expert_from_policy():
    torch.manual_seed(0)
    d = Discriminator(hidden=(32, 16))
    expert = torch.rand(500, 82) * 0.3  # two distinguishable clouds
    replay = ReplayBuffer(1000, 82)
    replay.add(torch.rand(500, 82) * 0.3 + 0.6)
    opt = torch.optim.Adam(d.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    first = apr_update(d, opt, expert, replay, updates=1, batch_size=64, w_gp=1.0, generator=g)
    last = apr_update(d, opt, expert, replay, updates=60, batch_size=64, w_gp=1.0, generator=g)
    assert last["loss"] < first["loss"]
    with torch.no_grad():
        assert d(expert).mean() > 0.5 and d(replay.contents()).mean() < -0.5
    # rollout rewards: expert-like transitions score higher than policy-like ones
    tr = torch.stack([expert[:20].reshape(10, 2, 82), replay.contents()[:20].reshape(10, 2, 82)], 1)
    r, logits = rollout_style_rewards(d, tr, 0.25)
    assert r.shape == (10, 2) and logits.shape == (10, 2, 2)
    assert r[:, 0].mean() > r[:, 1].mean() + 0.3
