"""Replay buffer: FIFO overwrite, capacity, uniform sampling, state round trip."""

import pytest
import torch
from apr_learning.rl.replay import ReplayBuffer


def rows(a, b, dim=3):
    return torch.arange(a, b, dtype=torch.float32)[:, None].repeat(1, dim)


def test_fifo_keeps_newest_in_order():
    rb = ReplayBuffer(5, 3)
    rb.add(rows(0, 3))
    assert len(rb) == 3 and rb.contents()[:, 0].tolist() == [0, 1, 2]
    rb.add(rows(3, 7))  # wraps: 0, 1 dropped
    assert len(rb) == 5 and rb.contents()[:, 0].tolist() == [2, 3, 4, 5, 6]
    rb.add(rows(7, 20))  # more than capacity at once
    assert rb.contents()[:, 0].tolist() == [15, 16, 17, 18, 19]


def test_sample_only_filled_rows_and_is_uniform():
    rb = ReplayBuffer(100, 3)
    rb.add(rows(0, 4))
    g = torch.Generator().manual_seed(0)
    s = rb.sample(40_000, g)[:, 0]
    assert set(s.unique().tolist()) == {0.0, 1.0, 2.0, 3.0}
    freq = torch.bincount(s.long(), minlength=4).float() / s.numel()
    # tol[any-x86]: sampling frequency of 40k seeded draws: ±0.01 is statistical
    assert torch.allclose(freq, torch.full((4,), 0.25), atol=0.01)


def test_sample_is_seeded():
    rb = ReplayBuffer(10, 3)
    rb.add(rows(0, 10))
    a = rb.sample(8, torch.Generator().manual_seed(3))
    b = rb.sample(8, torch.Generator().manual_seed(3))
    assert torch.equal(a, b)


def test_empty_and_bad_inputs():
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(3, 2).sample(1, torch.Generator())
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(0, 2)


def test_state_dict_round_trip_continues_fifo():
    rb = ReplayBuffer(4, 3)
    rb.add(rows(0, 6))
    rb2 = ReplayBuffer(4, 3)
    rb2.load_state_dict(rb.state_dict())
    rb.add(rows(6, 7))
    rb2.add(rows(6, 7))
    assert torch.equal(rb.contents(), rb2.contents())
    with pytest.raises(ValueError, match="does not match"):
        ReplayBuffer(5, 3).load_state_dict(rb.state_dict())
