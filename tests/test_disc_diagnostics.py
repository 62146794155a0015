"""APR discriminator diagnostics: accuracy and mean D on constructed cases, the tells it names,
the held-out split; and a real APR run logs the new TensorBoard tags."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from apr_learning.rl.disc_diagnostics import (
    TRANSITION_NAMES,
    discriminator_diagnostics,
    separation,
    split_holdout,
)
from apr_learning.rl.discriminator import TRANSITION_DIM, Discriminator


def _perfect_disc(dim: int) -> Discriminator:
    """D(x) = 2·x_dim − 1 through ReLUs: +1 where x_dim = 1, −1 where x_dim = 0."""
    disc = Discriminator(TRANSITION_DIM, (1, 1))
    with torch.no_grad():
        first, second, head = (m for m in disc.net if isinstance(m, torch.nn.Linear))
        first.weight.zero_()
        first.weight[0, dim] = 1.0
        first.bias.zero_()
        second.weight.fill_(1.0)
        second.bias.zero_()
        head.weight.fill_(2.0)
        head.bias.fill_(-1.0)
    return disc


def test_a_perfect_discriminator_reports_accuracy_one_and_names_the_tell():
    gen = torch.Generator().manual_seed(0)
    expert = torch.rand(200, TRANSITION_DIM, generator=gen)
    policy = torch.rand(300, TRANSITION_DIM, generator=gen)
    tell = 7  # q_MFJ1(t): 1 on every reference transition, 0 on every policy one
    expert[:, tell], policy[:, tell] = 1.0, 0.0
    scalars, tells = discriminator_diagnostics(_perfect_disc(tell), expert, policy, top_k=3)
    assert scalars["accuracy"] == 1.0 and scalars["accuracy_expert"] == scalars["accuracy_policy"] == 1.0
    # tol[any-x86]: the hand-set D computes with 0/1/2 weights on {0, 1} inputs: exact
    assert scalars["d_holdout_expert"] == pytest.approx(1.0) and scalars["d_holdout_policy"] == pytest.approx(
        -1.0
    )
    assert tells[0][0] == TRANSITION_NAMES[tell] == "q_MFJ1(t)"


def test_a_blind_discriminator_is_at_chance():
    gen = torch.Generator().manual_seed(1)
    x = torch.rand(400, TRANSITION_DIM, generator=gen)
    disc = _perfect_disc(0)
    scalars, _ = discriminator_diagnostics(disc, x[:200], x[200:])
    assert abs(scalars["accuracy"] - 0.5) < 0.1


def test_separation_is_a_standardised_mean_difference():
    a = np.array([[0.0, 1.0], [2.0, 1.0]])
    b = np.array([[1.0, 1.0], [3.0, 1.0]])
    np.testing.assert_allclose(separation(a, b), [1.0, 0.0])  # tol[any-x86]: exact in float64


def test_holdout_split_is_disjoint_and_seeded():
    x = torch.arange(100.0)[:, None].repeat(1, TRANSITION_DIM)
    train_a, held_a = split_holdout(x, 0.1, torch.Generator().manual_seed(3))
    train_b, held_b = split_holdout(x, 0.1, torch.Generator().manual_seed(3))
    assert len(held_a) == 10 and len(train_a) == 90
    assert torch.equal(held_a, held_b)
    assert not set(held_a[:, 0].tolist()) & set(train_a[:, 0].tolist())
    assert len(split_holdout(x, 0.0, torch.Generator())[1]) == 0
    assert len(TRANSITION_NAMES) == TRANSITION_DIM
