"""play(): the one episode loop: the IK prior alone or a policy, callbacks, caps, recorded infos."""

from __future__ import annotations

import numpy as np
from apr_hand.spec import ACTION_DIM
from apr_sim.env.episode import play
from apr_sim.env.piano_env import PianoEnv
from apr_sim.world.piano_geometry import midi_to_key
from apr_sim.world.songs import Note, Song


def _song() -> Song:
    return Song(name="short", notes=[Note(midi_to_key(62), 0.1, 0.5, 80, "right")])


def test_play_without_policy_is_the_ik_prior_stepped_by_hand():
    env = PianoEnv(_song())
    episode = play(env, None, seed=2)
    env.reset(seed=2)
    by_hand = []
    for _ in range(env.num_steps):
        _, reward, term, trunc, info = env.step(env.prior_residual())
        by_hand.append((reward, info["hand_joints"]))
        if term or trunc:
            break
    assert episode.num_steps == len(by_hand) == env.num_steps
    # tol[same-machine]: run-to-run determinism: the same env stepped twice in one process
    np.testing.assert_allclose(episode.rewards, [r for r, _ in by_hand])
    np.testing.assert_array_equal(episode.stacked("hand_joints"), np.asarray([j for _, j in by_hand]))
    assert episode.task_return == sum(episode.rewards)


def test_play_calls_the_policy_and_callbacks_and_honours_max_steps():
    env = PianoEnv(_song())
    seen_obs, resets, steps = [], [], []

    def policy(obs):
        seen_obs.append(obs.copy())
        return np.zeros(ACTION_DIM, np.float32)

    episode = play(
        env, policy, seed=0, max_steps=5, on_reset=resets.append, on_step=steps.append, record_qpos=True
    )
    assert episode.num_steps == 5 and len(seen_obs) == 5 and len(resets) == 1 and len(steps) == 5
    assert steps == episode.infos and len(episode.qpos) == 5 and episode.qpos[0].shape == (env.model.nq,)
    assert episode.stacked("hand_joints", with_reset=True).shape == (6, 2, 24)
    assert play(env, policy, seed=0, max_steps=0).num_steps == env.num_steps  # 0: the whole song
