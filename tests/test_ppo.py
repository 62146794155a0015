"""PPO clipped surrogate, value loss, KL estimator and one real update step."""

import math

import pytest
import torch
from apr_learning.rl.policy import ActorCritic, RunningNorm
from apr_learning.rl.ppo import PPOBatch, approx_kl, ppo_clip_loss, ppo_update, value_loss


def test_clip_loss_known_values():
    old = torch.zeros(4)
    # ratios e^x: 1.5, 0.5, 1.1, 0.7 ; advantages +, +, -, -
    new = torch.log(torch.tensor([1.5, 0.5, 1.1, 0.7]))
    adv = torch.tensor([2.0, 1.0, -1.0, -3.0])
    # min(ρA, clip(ρ)A): 1.2*2=2.4 ; min(.5, .8)=.5 ; min(-1.1,-1.1)=-1.1 ; min(-2.1, -2.4)=-2.4
    expected = -(2.4 + 0.5 - 1.1 - 2.4) / 4
    # tol[any-x86]: float32 exp/log within 1 ulp on any CPU: ~2e-7 from the exact value ≪ 1e-6
    assert ppo_clip_loss(new, old, adv, 0.2).item() == pytest.approx(expected, abs=1e-6)


def test_clip_loss_gradient_vanishes_outside_trust_region():
    old = torch.zeros(2)
    new = torch.log(torch.tensor([1.5, 1.1])).requires_grad_(True)
    adv = torch.tensor([1.0, 1.0])
    ppo_clip_loss(new, old, adv, 0.2).backward()
    # ρ=1.5 > 1+ε with A>0 is clipped (no gradient); ρ=1.1 inside: d/dlogp(-ρA/2) = -ρ/2
    assert new.grad[0].item() == 0.0
    # tol[any-x86]: float32 exp/log within 1 ulp on any CPU: ~1e-7 ≪ 1e-6
    assert new.grad[1].item() == pytest.approx(-1.1 / 2, abs=1e-6)


def test_clip_loss_equals_pg_at_ratio_one():
    adv = torch.randn(10)
    lp = torch.randn(10)
    # tol[any-x86]: ratio exp(0) = 1 exactly; float32 mean of 10: ~1e-7 ≪ 1e-6
    assert ppo_clip_loss(lp, lp, adv, 0.2).item() == pytest.approx(-adv.mean().item(), abs=1e-6)


def test_value_loss_clipped_is_pessimistic():
    new, old, ret = torch.tensor([2.0]), torch.tensor([0.0]), torch.tensor([3.0])
    # tol[any-x86] (block): exact in float32
    assert value_loss(new, old, ret, None).item() == pytest.approx(0.5)
    # clipped V = 0.2 -> (0.2-3)² = 7.84 > 1
    assert value_loss(new, old, ret, 0.2).item() == pytest.approx(0.5 * 7.84)


def test_approx_kl_zero_for_identical_and_matches_true_kl():
    lp = torch.randn(5)
    # tol[any-x86]: identical log-probs: exactly 0
    assert approx_kl(lp, lp).item() == pytest.approx(0.0, abs=1e-7)
    torch.manual_seed(0)
    p, q = torch.distributions.Normal(0.0, 1.0), torch.distributions.Normal(0.1, 1.0)
    x = p.sample((200_000,))
    est = approx_kl(q.log_prob(x), p.log_prob(x)).item()
    # tol[any-x86]: Monte-Carlo estimate from 200k samples: statistical error ≪ 5 %
    assert est == pytest.approx(torch.distributions.kl_divergence(p, q).item(), rel=0.05)


def test_running_norm_matches_batch_moments():
    torch.manual_seed(0)
    x = torch.randn(300, 3) * torch.tensor([1.0, 5.0, 0.1]) + torch.tensor([2.0, -1.0, 0.0])
    rn = RunningNorm(3)
    for chunk in x.split(70):
        rn.update(chunk)
    # tol[any-x86]: float32 vs float64 moments of 300 samples: ~1e-6 ≪ 1e-4
    assert torch.allclose(rn.mean.float(), x.mean(0), atol=1e-4)
    # tol[any-x86]: float32 vs float64 moments of 300 samples: ~1e-6 relative ≪ 1e-3
    assert torch.allclose(rn.var.float(), x.var(0, unbiased=False), rtol=1e-3)


def test_actor_critic_shapes_init_and_logprob():
    torch.manual_seed(0)
    ac = ActorCritic(10, 47, (32, 16), init_log_std=-0.5, normalize_obs=True)
    obs = torch.randn(8, 10)
    a, lp, ent, v = ac.act(obs)
    assert a.shape == (8, 47) and lp.shape == (8,) and ent.shape == (8,) and v.shape == (8,)
    # small actor head: residual starts ~0
    assert ac.mean_action(obs).abs().max() < 0.1
    # log-prob of a diagonal Gaussian by hand
    mu, sigma = ac.mean_action(obs), math.exp(-0.5)
    by_hand = (-0.5 * ((a - mu) / sigma) ** 2 - math.log(sigma) - 0.5 * math.log(2 * math.pi)).sum(-1)
    # tol[any-x86]: float32 Gaussian log-prob, two formulas over 47 dims: ~1e-5 ≪ 1e-4
    assert torch.allclose(lp, by_hand, atol=1e-4)


def test_ppo_update_raises_advantaged_action_probability():
    torch.manual_seed(0)
    ac = ActorCritic(4, 2, (16,), init_log_std=0.0, normalize_obs=False)
    obs = torch.randn(64, 4)
    with torch.no_grad():
        act, lp, _, v = ac.act(obs)
    adv = act[:, 0].clone()  # reward actions with a large first component
    batch = PPOBatch(obs, act, lp, v, adv, v + adv)
    opt = torch.optim.Adam(ac.parameters(), lr=1e-2)
    stats = ppo_update(
        ac,
        opt,
        batch,
        epochs=4,
        num_minibatches=2,
        clip_coef=0.2,
        vf_coef=0.5,
        ent_coef=0.0,
        max_grad_norm=0.5,
        norm_adv=True,
        clip_vloss=True,
        target_kl=None,
        generator=torch.Generator().manual_seed(0),
    )
    with torch.no_grad():
        mean_after = ac.mean_action(obs)[:, 0].mean().item()
    assert mean_after > 0.05
    assert stats["approx_kl"] >= 0.0 and math.isfinite(stats["policy_loss"])
