"""play(): the one loop that plays an episode of a PianoEnv with a policy (or the IK prior alone).

Training's periodic evaluation, ``apr_learning.eval.evaluate`` (tables, rollout files, videos),
``apr_sim.media.render``, ``apr_learning.eval.ik_prior_eval`` and ``piano_sim``'s ROS loop all play their
episodes with it; what they do with each step (film it, publish it, keep its info, score it) is a
callback or the returned infos.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

Policy = Callable[[np.ndarray], np.ndarray]
"""Observation (obs_dim,) -> residual action δa (47,)."""


@dataclass
class Episode:
    """What one call of :func:`play` saw: the reset's info, then each step's info and reward."""

    reset_info: dict[str, Any]
    infos: list[dict[str, Any]] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    qpos: list[np.ndarray] = field(default_factory=list)  # after each step, when record_qpos

    @property
    def num_steps(self) -> int:
        return len(self.infos)

    @property
    def task_return(self) -> float:
        """r^G summed over the episode."""
        return float(sum(self.rewards))

    def stacked(self, key: str, with_reset: bool = False) -> np.ndarray:
        """``info[key]`` of every step as one array (the reset's first with ``with_reset``)."""
        rows = ([self.reset_info[key]] if with_reset else []) + [i[key] for i in self.infos]
        return np.asarray(rows)


def play(
    env: Any,
    policy: Policy | None = None,
    *,
    seed: int | None = 0,
    max_steps: int | None = None,
    on_reset: Callable[[dict[str, Any]], None] | None = None,
    on_step: Callable[[dict[str, Any]], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    record_qpos: bool = False,
    progress: str | None = None,
) -> Episode:
    """Reset ``env`` with ``seed`` and step it until the song ends or ``max_steps`` (None: the
    whole song). ``policy`` None plays the IK prior alone (``env.prior_residual()``: zero
    residual, sustain pedal on the goal). ``on_reset(info)`` / ``on_step(info)`` are called after
    the reset and after each step (e.g. a video recorder's ``add_step``); ``should_stop()``, asked
    before each step, ends the episode early when true (a signal, a closed viewer); ``progress`` is
    a tqdm label (None: no bar)."""
    obs, info = env.reset(seed=seed)
    episode = Episode(reset_info=info)
    if on_reset is not None:
        on_reset(info)
    steps = env.num_steps if max_steps is None or max_steps <= 0 else min(int(max_steps), env.num_steps)
    data = getattr(env, "data", None) if record_qpos else None
    zero = np.zeros(env.action_dim, dtype=np.float32)
    prior = getattr(env, "prior_residual", lambda: zero)  # envs without a prior: zero residual
    ticks: Any = range(steps)
    if progress is not None:
        from tqdm import tqdm

        ticks = tqdm(ticks, desc=progress, leave=False)
    for _ in ticks:
        if should_stop is not None and should_stop():
            break
        action = prior() if policy is None else np.asarray(policy(obs), dtype=np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        episode.infos.append(info)
        episode.rewards.append(float(reward))
        if data is not None:
            episode.qpos.append(np.array(data.qpos, dtype=np.float64))
        if on_step is not None:
            on_step(info)
        if terminated or truncated:
            break
    return episode
