"""Termination and auto-reset written once (apr_sim.env.auto_reset) for one env and a batch."""

from __future__ import annotations

import numpy as np
import pytest
from apr_sim.env.auto_reset import advance, finish_step


def test_advance_ends_after_the_last_step_and_holds_the_last_row():
    assert advance(0, 3) == (1, False, 1)
    assert advance(2, 3) == (3, True, 2)
    torch = pytest.importorskip("torch")
    nxt, term, row = advance(torch.tensor([0, 1, 2]), 3)
    assert nxt.tolist() == [1, 2, 3] and term.tolist() == [False, False, True] and row.tolist() == [1, 2, 2]


def test_one_env_resets_only_when_done():
    calls = []

    def reset(done):
        calls.append(done)
        return np.full(4, 9.0), np.full((2, 41), 7.0)

    obs, phi = np.arange(4.0), np.ones((2, 41))
    out = finish_step(obs, phi, False, False, reset)
    assert not calls and not out["done"]
    np.testing.assert_array_equal(out["obs"], obs)
    np.testing.assert_array_equal(out["reset_apr_features"], phi)  # Φ(s_t+1) without a branch
    assert out["obs"] is not obs
    out = finish_step(obs, phi, False, True, reset)  # a truncation resets too
    assert calls == [True] and out["done"]
    np.testing.assert_array_equal(out["final_observation"], obs)
    np.testing.assert_array_equal(out["obs"], np.full(4, 9.0))
    np.testing.assert_array_equal(out["reset_apr_features"], np.full((2, 41), 7.0))


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_a_batch_takes_reset_rows_where_done(backend):
    xp = np if backend == "numpy" else pytest.importorskip("torch")
    obs = xp.asarray(np.arange(12.0).reshape(3, 4))
    phi = xp.asarray(np.ones((3, 2, 41)))
    term = xp.asarray(np.array([False, True, False]))
    trunc = xp.asarray(np.array([False, False, True]))

    def reset(done):
        assert np.asarray(done).tolist() == [False, True, True]
        return obs * 0 - 1, phi * 0 + 5

    out = finish_step(obs, phi, term, trunc, reset)
    got = {k: np.asarray(v) for k, v in out.items()}
    np.testing.assert_array_equal(got["done"], [False, True, True])
    np.testing.assert_array_equal(got["final_observation"], np.arange(12.0).reshape(3, 4))
    np.testing.assert_array_equal(got["obs"][0], np.arange(4.0))
    np.testing.assert_array_equal(got["obs"][1:], -1.0)
    np.testing.assert_array_equal(got["reset_apr_features"][0], 1.0)
    np.testing.assert_array_equal(got["reset_apr_features"][1:], 5.0)


def test_vec_env_rows_follow_the_contract():
    """VecPianoEnv (workers, per env) fills the same fields the same way: a row not reset reports
    its own terminal observation and Φ; a finished row its next episode's first."""
    from apr_sim.vec.vec_env import VecPianoEnv

    with VecPianoEnv("c_major_scale", 2, 1) as envs:
        envs.reset(seed=0)
        zero = np.zeros((2, envs.action_dim), dtype=np.float32)
        obs, _, term, _, info = envs.step(zero)
        assert not term.any()
        np.testing.assert_array_equal(info["final_observation"], obs)
        np.testing.assert_array_equal(info["reset_apr_features"], info["apr_features"])
