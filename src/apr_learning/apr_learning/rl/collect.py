"""Phase 1 of the paper's loop: collect one rollout of T steps in N envs into (T, N, ...) storage.

``collect_rollout`` is CleanRL's rollout loop with two changes that leave the algorithm as it is:

* **the critic runs once per rollout**, on all T·N stored observations at the end, instead of once
  per step: PPO needs V(s_t) under the parameters that collected the rollout, and those (and the
  observation normaliser's statistics) do not change during it. On a CPU a forward of the paper's
  1024-256 critic on N = 4 observations is memory-bound (it reads all 26 MB of weights for 4 rows),
  so this halves the network's time per step;
* **pipelining**: the envs are split into ``groups`` contiguous row groups; while the env workers
  step one group the policy samples the next group's actions (``step_async`` / ``step_wait`` of the
  vectorised env). The actions of a group depend only on its own observations, so every
  transition is the one the synchronous loop would make; only the order in which the Gaussian
  noise is drawn differs. ``groups=1`` is the synchronous loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from apr_sim.env.vec_protocol import VecEnv

from apr_learning.eval.task_metrics import per_step_prf
from apr_learning.methods import Method
from apr_learning.rl.config import ConfigError, TrainConfig
from apr_learning.rl.policy import ActorCritic
from apr_learning.rl.storage import RolloutStorage

__all__ = ["EnvCursor", "RolloutStats", "RolloutStorage", "collect_rollout", "row_groups"]

CRITIC_CHUNK = 4096
"""Observations per batched critic forward after a rollout (bounds its activation memory)."""


@dataclass
class EnvCursor:
    """What carries over from one rollout to the next: the envs' current observations, Φ of their
    current states and the returns of the running episodes."""

    obs: np.ndarray  # (N, obs_dim)
    phi: np.ndarray | None  # (N, 2, 41); None when no method needs Φ
    ep_return: np.ndarray  # (N,)

    @classmethod
    def reset(cls, envs: VecEnv, seed: int, need_features: bool) -> EnvCursor:
        obs, info = envs.reset(seed=seed)
        phi = None
        if need_features:
            if info.get("apr_features") is None:
                raise ConfigError("the env reports no apr_features (is apr_hand.features installed?)")
            phi = np.asarray(info["apr_features"], dtype=np.float32)
        return cls(np.asarray(obs, dtype=np.float32), phi, np.zeros(len(obs)))


@dataclass
class RolloutStats:
    """Per-rollout means for logging, the bootstrap value, and whether Ctrl-C cut it short."""

    next_value: torch.Tensor  # (N,), V(s_T)
    reward_terms: dict[str, float]  # mean per env step of each r^G term
    f1: float  # mean per-step key F1
    episode_returns: list[float] = field(default_factory=list)
    interrupted: bool = False


def next_features(info: dict[str, Any], done: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Φ(s_t+1) of each env's step, Φ of the state the next step starts from), each (n, 2, 41).

    The vectorised env keeps the terminal step's values in ``info`` and reports an auto-reset env's
    new first state under ``reset_apr_features``: the last transition of an episode is
    (s_T-1, s_T), never (s_T-1, s_0 of the next episode).
    """
    phi_next = np.asarray(info["apr_features"], dtype=np.float32)
    phi_start = np.where(
        done[:, None, None], np.asarray(info["reset_apr_features"], dtype=np.float32), phi_next
    )
    return phi_next, phi_start


def step_f1(info: dict[str, Any]) -> np.ndarray:
    """Per-env per-step key F1 (RoboPianist convention) for the progress bar / TensorBoard."""
    return per_step_prf(np.asarray(info["key_activation"]), np.asarray(info["goal_keys"]))[2]


def row_groups(num_envs: int, groups: int) -> list[slice]:
    """``groups`` contiguous, near-equal row slices covering 0..num_envs-1 (fewer if N < groups)."""
    bounds = np.linspace(0, num_envs, max(1, min(groups, num_envs)) + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


@torch.inference_mode()
def batched_values(agent: ActorCritic, obs: torch.Tensor, device: torch.device) -> torch.Tensor:
    """V(obs) of (..., obs_dim) observations in chunks, on the CPU."""
    flat = obs.reshape(-1, obs.shape[-1])
    out = [agent.value(c.to(device)).cpu() for c in flat.split(CRITIC_CHUNK)]
    return torch.cat(out).reshape(obs.shape[:-1])


@dataclass
class RolloutTally:
    """Running sums of a rollout for its statistics: reward terms, per-step F1, finished returns."""

    sums: dict[str, float] = field(default_factory=dict)
    f1: float = 0.0
    returns: list[float] = field(default_factory=list)


def record_step(
    storage: RolloutStorage, cursor: EnvCursor, t: int, g: slice, step: tuple, method: Method | None,
    tally: RolloutTally,
) -> None:  # fmt: skip
    """Store step ``t`` of env rows ``g`` (the env's (obs, r^G, terminated, truncated, info)),
    advance the cursor, add the method's per-step reward and the statistics."""
    obs, r_task, term, trunc, info = step
    done = np.logical_or(term, trunc)
    cursor.obs[g] = obs
    storage.r_task[t, g] = torch.as_tensor(r_task, dtype=torch.float32)
    storage.dones[t, g] = torch.as_tensor(done, dtype=torch.float32)
    if cursor.phi is not None:
        phi_next, phi_start = next_features(info, done)
        storage.phi[t, g], storage.phi_next[t, g] = (
            torch.from_numpy(cursor.phi[g]),
            torch.from_numpy(phi_next),
        )
        cursor.phi[g] = phi_start
    if method is not None and method.step_keys:
        storage.r_aux[t, g] = method.step_reward({k: torch.as_tensor(info[k]) for k in method.step_keys})
    for k, v in info["reward_terms"].items():
        tally.sums[k] = tally.sums.get(k, 0.0) + float(np.sum(v))
    tally.f1 += float(step_f1(info).sum())
    ep_return = cursor.ep_return[g]  # a view: updates the cursor
    ep_return += r_task
    for i in np.flatnonzero(done):
        tally.returns.append(float(ep_return[i]))
        ep_return[i] = 0.0


def collect_rollout(
    envs: VecEnv,
    agent: ActorCritic,
    storage: RolloutStorage,
    cursor: EnvCursor,
    cfg: TrainConfig,
    device: torch.device,
    stop: Callable[[], bool] = lambda: False,
    method: Method | None = None,
) -> RolloutStats:
    """Fill ``storage`` with T = storage.num_steps steps of every env (module docstring); advances
    ``cursor``. ``method.step_reward`` gives r_aux per step when the method has ``step_keys``. Stops
    early, with ``interrupted``, when ``stop()`` turns true (Ctrl-C)."""
    n, steps = len(cursor.obs), storage.num_steps
    pipelined = cfg.run.rollout_groups > 1 and envs.supports_async
    groups = row_groups(n, cfg.run.rollout_groups) if pipelined else [slice(0, n)]
    tally = RolloutTally()

    def act(t: int, g: slice) -> None:
        obs_t = torch.from_numpy(cursor.obs[g])
        with torch.inference_mode():
            action, logp = agent.sample(obs_t.to(device))
        storage.obs[t, g], storage.actions[t, g], storage.logp[t, g] = obs_t, action.cpu(), logp.cpu()
        residual = action.clamp(-cfg.policy.clip_action, cfg.policy.clip_action).cpu().numpy()
        if pipelined:
            envs.step_async(residual, g)
        else:
            result[0] = envs.step(residual)

    def record(t: int, g: slice, step: tuple) -> None:
        record_step(storage, cursor, t, g, step, method, tally)

    def wait(g: slice) -> tuple:
        return envs.step_wait(g) if pipelined else result[0]

    result: list[Any] = [None]
    # The policy forward on a few observations is tiny: one torch thread leaves the cores to the
    # env workers (idle OpenMP threads spin and steal their CPU); the updates use them all.
    torch_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    sent, interrupted = -1, False
    try:
        for t in range(steps):
            if stop():
                interrupted = True
                break
            for g in groups:  # group g's step t-1 is collected, then its step t is started
                if t > 0:
                    record(t - 1, g, wait(g))
                act(t, g)
            sent = t
        if sent >= 0:
            for g in groups:
                record(sent, g, wait(g))
    except Exception:
        if not stop():  # the workers died of the same Ctrl-C otherwise
            raise
        interrupted = True
    finally:
        torch.set_num_threads(torch_threads)
    if interrupted:
        return RolloutStats(torch.zeros(n), {}, 0.0, tally.returns, interrupted=True)
    storage.values[:] = batched_values(agent, storage.obs, device)
    next_value = batched_values(agent, torch.from_numpy(cursor.obs), device)
    count = steps * n
    return RolloutStats(
        next_value, {k: v / count for k, v in tally.sums.items()}, tally.f1 / count, tally.returns
    )
