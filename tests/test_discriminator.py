"""Discriminator architecture, orthogonal init gains, shared weights over hands."""

import math

import pytest
import torch
from apr_learning.rl.discriminator import Discriminator, discriminate_hands, hand_transitions
from torch import nn


def test_paper_architecture():
    d = Discriminator()
    linears = [m for m in d.net if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(82, 1024), (1024, 256), (256, 1)]
    assert [type(m) for m in d.net] == [nn.Linear, nn.ReLU, nn.Linear, nn.ReLU, nn.Linear]
    # unbounded logit, no squashing: with zero biases at init D is positively homogeneous
    x = torch.rand(4, 82)
    # tol[any-x86]: float32; reordered sums over 1024 differ ~1e-6 relative ≪ 1e-4
    assert torch.allclose(d(100.0 * x), 100.0 * d(x), rtol=1e-4, atol=1e-4)


def test_orthogonal_init_gains():
    torch.manual_seed(0)
    d = Discriminator()
    w1, w2, w3 = (m.weight.detach().double() for m in d.net if isinstance(m, nn.Linear))
    # (1024, 82): orthonormal columns scaled by √2 -> Wᵀ W = 2 I
    # tol[any-x86]: float32 orthogonal init: WᵀW − 2I ~ 1e-6 ≪ 1e-4
    assert torch.allclose(w1.T @ w1, 2.0 * torch.eye(82, dtype=torch.float64), atol=1e-4)
    # (256, 1024): orthonormal rows scaled by √2 -> W Wᵀ = 2 I
    # tol[any-x86]: float32 orthogonal init: WWᵀ − 2I ~ 1e-6 ≪ 1e-4
    assert torch.allclose(w2 @ w2.T, 2.0 * torch.eye(256, dtype=torch.float64), atol=1e-4)
    # head (1, 256): unit-norm row, gain 1.0
    # tol[any-x86]: float32 orthogonal init: norm off by ~1e-7 ≪ 1e-5
    assert torch.linalg.norm(w3).item() == pytest.approx(1.0, abs=1e-5)
    assert all(m.bias.abs().max() == 0 for m in d.net if isinstance(m, nn.Linear))
    # singular values all equal the gain
    # tol[any-x86]: float32 orthogonal init: singular values off by ~1e-6 ≪ 1e-4
    assert torch.allclose(
        torch.linalg.svdvals(w2), torch.full((256,), math.sqrt(2), dtype=torch.float64), atol=1e-4
    )


def test_shared_weights_over_hands():
    torch.manual_seed(0)
    d = Discriminator(hidden=(32, 16))
    phi_t, phi_n = torch.rand(5, 2, 41), torch.rand(5, 2, 41)
    x = hand_transitions(phi_t, phi_n)
    assert x.shape == (5, 2, 82)
    logits = discriminate_hands(d, x)
    assert logits.shape == (5, 2)
    # same D for both hands: swapping the hands swaps the logits
    swapped = discriminate_hands(d, x.flip(1))
    # tol[same-machine]: one GEMM, rows swapped; atol 1e-8 leaves no room for another CPU's rounding near 0
    assert torch.allclose(swapped, logits.flip(1))
    # tol[same-machine]: float32 GEMMs of 5 vs 10 rows; atol 1e-8: a logit near 0 needs them to round alike
    assert torch.allclose(logits[:, 0], d(torch.cat([phi_t[:, 0], phi_n[:, 0]], -1)))
    with pytest.raises(ValueError, match="feature arrays"):
        hand_transitions(torch.rand(5, 2, 40), torch.rand(5, 2, 40))


def test_input_normalization_is_inside_d():
    d = Discriminator(hidden=(8,))
    x = torch.rand(3, 82)
    before = d(x)
    d.set_input_normalization(torch.full((82,), 0.5), torch.full((82,), 2.0))
    # tol[same-machine]: the same op sequence; atol 1e-8: a logit near 0 needs both to round alike
    assert torch.allclose(d(x), d.net((x - 0.5) / 2.0).squeeze(-1))
    assert not torch.allclose(d(x), before)  # tol[any-x86]: a change of O(1), not of round-off
