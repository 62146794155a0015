"""Pipelined rollouts: step_async/step_wait on row groups equal the synchronous step, and
collect_rollout's transitions and values do not depend on the number of row groups."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from apr_hand.spec import ACTION_DIM
from apr_learning.rl.collect import EnvCursor, RolloutStorage, collect_rollout, row_groups
from apr_learning.rl.config import make_config
from apr_learning.rl.policy import ActorCritic
from apr_sim.vec.vec_env import VecPianoEnv
from apr_sim.world.piano_geometry import midi_to_key
from apr_sim.world.songs import Note, Song


def _short_song() -> Song:
    """0.6 s (12 control steps): the rollouts below cross an auto-reset."""
    return Song(name="short", notes=[Note(midi_to_key(62), 0.1, 0.5, 80, "right")])


def assert_same(a, b) -> None:
    """Equal nested dicts / tuples / lists of arrays (also used by test_ray_vec_env)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            assert_same(a[k], b[k])
    elif isinstance(a, tuple | list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert_same(x, y)
    else:
        np.testing.assert_array_equal(a, b)


def split_steps_equal_full_steps(make_env, groups: list[slice], steps: int) -> None:
    """The same actions, once as whole steps and once as step_async per group: the same rows.
    The two envs live one after the other (a Ray test cluster has CPUs for one)."""
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, 64, ACTION_DIM)).astype(np.float32)
    with make_env() as sync:
        sync.reset(seed=3)
        full = [sync.step(a[: sync.num_envs]) for a in actions]
    with make_env() as piped:
        piped.reset(seed=3)
        for a, expected in zip(actions, full, strict=True):
            for g in groups:
                piped.step_async(a[g], g)
            for g in groups:
                assert_same(piped.step_wait(g), _rows(expected, g))


def _rows(result, g: slice):
    obs, rew, term, trunc, info = result

    def cut(x):
        return {k: cut(v) for k, v in x.items()} if isinstance(x, dict) else x[g]

    return obs[g], rew[g], term[g], trunc[g], cut(info)


@pytest.mark.parametrize("workers", [1, 2])
def test_step_async_groups_equal_synchronous_steps(workers):
    """One worker stepping two groups in turn, or each group on its own worker: the same rows."""
    song = _short_song()
    split_steps_equal_full_steps(lambda: VecPianoEnv(song, 4, workers), [slice(0, 2), slice(2, 4)], steps=15)


def test_step_async_rejects_overlap_wrong_order_and_shapes():
    with VecPianoEnv(_short_song(), 4, 1) as env:
        env.reset(seed=0)
        zeros = np.zeros((2, ACTION_DIM), np.float32)
        env.step_async(zeros, slice(0, 2))
        with pytest.raises(RuntimeError, match="overlap"):
            env.step_async(zeros, slice(1, 3))
        env.step_async(zeros, slice(2, 4))
        with pytest.raises(RuntimeError, match="order"):
            env.step_wait(slice(2, 4))
        with pytest.raises(RuntimeError, match="pending"):
            env.step(np.zeros((4, ACTION_DIM), np.float32))
        env.step_wait(slice(0, 2))
        env.step_wait(slice(2, 4))
        with pytest.raises(ValueError, match=r"\(1, 47\)"):
            env.step_async(zeros, slice(0, 1))
        with pytest.raises(ValueError, match="contiguous"):
            env.step_async(zeros, slice(3, 3))


def test_row_groups_cover_every_row_once():
    for n in range(1, 9):
        for k in range(1, 5):
            groups = row_groups(n, k)
            assert len(groups) == min(n, k)
            rows = [i for g in groups for i in range(g.start, g.stop)]
            assert rows == list(range(n))


def step_reward_method(cfg):
    """The run's method object (one with a per-step reward: it needs no reference data)."""
    from apr_learning.methods import MethodContext, method_class

    context = MethodContext(cfg, torch.device("cpu"), torch.Generator().manual_seed(0))
    return method_class(cfg.method)(cfg.method_settings, context)


@pytest.mark.parametrize("method", ["apr", "pianomime"])
def test_collect_rollout_is_the_same_for_one_or_two_groups(method):
    """A (nearly) deterministic policy, so that only the pipelining differs: the stored transitions,
    Φ, rewards and dones agree, and the batched critic values equal a per-step critic."""
    song = _short_song()
    results = []
    for groups in (1, 2):
        cfg = make_config("smoke", method=method, reference="unused.npz", rollout_groups=groups)
        with VecPianoEnv(song, 4, 1) as envs:
            torch.manual_seed(0)
            agent = ActorCritic(envs.observation_dim, ACTION_DIM, (32, 32), -30.0, True)
            storage = RolloutStorage.zeros(20, 4, envs.observation_dim, ACTION_DIM)
            cursor = EnvCursor.reset(envs, seed=5, need_features=method == "apr")
            # PianoMime's tracking reward per step (APR's style reward comes after the rollout)
            tracking = step_reward_method(cfg) if method == "pianomime" else None
            stats = collect_rollout(envs, agent, storage, cursor, cfg, torch.device("cpu"), method=tracking)
            assert not stats.interrupted and stats.episode_returns  # the 12-step song reset
            with torch.no_grad():
                per_step = torch.stack([agent.value(storage.obs[t]) for t in range(20)])
            # tol[any-x86]: float32 critic, chunked vs per-step rows: ~1e-7 ≪ assert_close's atol 1e-5
            torch.testing.assert_close(storage.values, per_step)
            results.append((storage, stats))
    (a, sa), (b, sb) = results
    for name in ("obs", "r_task", "r_aux", "dones", "phi", "phi_next"):
        # tol[same-machine]: 20 contact-dynamics steps from actions that may differ in the last bits
        torch.testing.assert_close(getattr(a, name), getattr(b, name), msg=name)
    # tol[same-machine]: after 20 contact-dynamics steps (4 rows vs 2 + 2: last-bit action differences)
    torch.testing.assert_close(sa.next_value, sb.next_value)
    # tol[same-machine] (block): after 20 contact-dynamics steps (last-bit action differences)
    assert sa.f1 == pytest.approx(sb.f1) and sa.episode_returns == pytest.approx(sb.episode_returns)
    assert sa.reward_terms == pytest.approx(sb.reward_terms)


def test_collect_rollout_stops_when_asked_and_leaves_no_call_pending():
    song = _short_song()
    cfg = make_config("smoke", method="task")
    with VecPianoEnv(song, 4, 1) as envs:
        agent = ActorCritic(envs.observation_dim, ACTION_DIM, (32, 32), -1.5, True)
        storage = RolloutStorage.zeros(20, 4, envs.observation_dim, ACTION_DIM)
        cursor = EnvCursor.reset(envs, seed=5, need_features=False)
        calls = {"n": 0}

        def stop_after_five() -> bool:
            calls["n"] += 1
            return calls["n"] > 5

        stats = collect_rollout(envs, agent, storage, cursor, cfg, torch.device("cpu"), stop_after_five)
        assert stats.interrupted
        envs.reset(seed=1)  # a pending step_async would make this raise


def test_the_collectors_f1_is_the_evaluations():
    """The collector's per-step F1 (torch, on the rollout's device) equals task_metrics.per_step_prf's
    F1 (numpy): one function, ``task_metrics.step_key_f1``, for both."""
    from apr_learning.eval.task_metrics import per_step_prf, step_key_f1

    rng = np.random.default_rng(0)
    active = rng.random((64, 88)) < 0.05
    goal = rng.random((64, 88)) < 0.05
    active[:4], goal[:4] = False, False  # nothing to press, nothing pressed: F1 = 1
    goal[4:8] = active[4:8]  # exact
    want = per_step_prf(active, goal)[2]
    got = step_key_f1(torch.from_numpy(active), torch.from_numpy(goal)).numpy()
    # tol[any-x86]: 2·tp / (2·tp + fp + fn) of small integers in float32 vs float64: ≤ 6e-8 relative
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert got[:8].tolist() == [1.0] * 8
