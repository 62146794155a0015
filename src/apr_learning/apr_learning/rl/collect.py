"""Phase 1 of the paper's loop: collect one rollout of T steps in N envs into (T, N, ...) storage.

One collector for every env backend. The envs' steps reach it as tensors on the storage's device
(``EnvSteps``): a host ``VecEnv`` (``VecPianoEnv``, ``RayVecPianoEnv``) through its numpy arrays,
read as CPU tensors; a ``DeviceVecEnv`` (``WarpPianoEnv``) as the tensors it returns, so a GPU
rollout never leaves the GPU (the env itself still reads a few scalars per step: its NaN check on
the residuals, whether any world ended, the IK's convergence test). From there the same torch code
stores transitions, Φ, rewards, the method's per-step reward and the statistics.

``collect_rollout`` is CleanRL's rollout loop with two changes that leave the algorithm as it is:

* **the critic runs once per rollout**, on all T·N stored observations at the end, instead of once
  per step: PPO needs V(s_t) under the parameters that collected the rollout, and those (and the
  observation normaliser's statistics) do not change during it. On a CPU a forward of the paper's
  1024-256 critic on N = 4 observations is memory-bound (it reads all 26 MB of weights for 4 rows),
  so this halves the network's time per step;
* **pipelining** (an ``AsyncVecEnv``): the envs are split into ``groups`` contiguous row groups;
  while the env workers step one group the policy samples the next group's actions
  (``step_async`` / ``step_wait``). The actions of a group depend only on its own observations, so
  every transition is the one the synchronous loop would make; only the order in which the
  Gaussian noise is drawn differs. ``groups=1`` is the synchronous loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from apr_sim.env.vec_protocol import VecEnv

from apr_learning.eval.task_metrics import step_key_f1
from apr_learning.methods import Method
from apr_learning.rl.config import ConfigError, TrainConfig
from apr_learning.rl.policy import ActorCritic
from apr_learning.rl.storage import RolloutStorage

__all__ = ["EnvCursor", "RolloutStats", "RolloutStorage", "collect_rollout", "row_groups"]

CRITIC_CHUNK = 4096
"""Observations per batched critic forward after a rollout (bounds its activation memory)."""
REWARD_TERMS = ("key", "sustain", "forearm")
"""The terms of r^G the step info reports (``reward_<term>``), logged as rollout means."""


def _tensor(x: Any, device: torch.device, dtype: torch.dtype | None = None) -> torch.Tensor:
    return torch.as_tensor(
        np.asarray(x) if not isinstance(x, torch.Tensor) else x, device=device, dtype=dtype
    )


@dataclass
class EnvCursor:
    """What carries over from one rollout to the next, on the storage's device: the envs' current
    observations, Φ of their current states and the returns of the running episodes."""

    obs: torch.Tensor  # (N, obs_dim) float32
    phi: torch.Tensor | None  # (N, 2, 41); None when no method needs Φ
    ep_return: torch.Tensor  # (N,) float32

    @classmethod
    def reset(cls, envs: VecEnv, seed: int, need_features: bool) -> EnvCursor:
        """Reset every env; the cursor lives where the envs' tensors do (the CPU for host envs)."""
        obs, info = envs.reset_tensors(seed=seed) if envs.on_device else envs.reset(seed=seed)
        device = obs.device if isinstance(obs, torch.Tensor) else torch.device("cpu")
        phi = None
        if need_features:
            if info.get("apr_features") is None:
                raise ConfigError("the env reports no apr_features (is apr_hand.features installed?)")
            phi = _tensor(info["apr_features"], device, torch.float32)
        obs = _tensor(obs, device, torch.float32)
        return cls(obs, phi, torch.zeros(obs.shape[0], device=device))


@dataclass
class RolloutStats:
    """Per-rollout means for logging, the bootstrap value, and whether Ctrl-C cut it short."""

    next_value: torch.Tensor  # (N,), V(s_T)
    reward_terms: dict[str, float]  # mean per env step of each r^G term
    f1: float  # mean per-step key F1
    episode_returns: list[float] = field(default_factory=list)
    interrupted: bool = False


class EnvSteps:
    """A backend's steps of row groups as tensors on the cursor's device: ``start(rows, action)``
    then ``finish(rows)`` -> {obs, reward, done, reward_<term>, key_activation, goal_keys,
    apr_features, reset_apr_features, and the method's step keys}, the names ``WarpPianoEnv``'s
    ``step_tensors`` gives them."""

    def __init__(self, envs: VecEnv, groups: int, keys: tuple[str, ...], clip: float) -> None:
        self.envs, self.keys, self.clip = envs, keys, clip
        self.pipelined = groups > 1 and envs.supports_async
        self.groups = row_groups(envs.num_envs, groups) if self.pipelined else [slice(0, envs.num_envs)]
        self._last: Any = None

    def start(self, rows: slice, action: torch.Tensor) -> None:
        residual = action.clamp(-self.clip, self.clip)
        if self.envs.on_device:
            self._last = self.envs.step_tensors(residual)
        elif self.pipelined:
            self.envs.step_async(residual.cpu().numpy(), rows)
        else:
            self._last = self.envs.step(residual.cpu().numpy())

    def finish(self, rows: slice) -> dict[str, torch.Tensor]:
        if self.envs.on_device:
            return self._last
        obs, reward, term, trunc, info = self.envs.step_wait(rows) if self.pipelined else self._last
        cpu = torch.device("cpu")
        out = {"obs": obs, "reward": reward, "done": np.logical_or(term, trunc)}
        out |= {f"reward_{k}": info["reward_terms"][k] for k in REWARD_TERMS}
        for key in ("key_activation", "goal_keys", "apr_features", "reset_apr_features", *self.keys):
            if info.get(key) is not None:
                out[key] = info[key]
        return {k: _tensor(v, cpu) for k, v in out.items()}


@dataclass
class RolloutTally:
    """Running sums of a rollout, on its device (read once at the end): r^G terms, per-step F1, and
    each finished episode's return (NaN elsewhere: a masked select per step would sync a GPU)."""

    terms: torch.Tensor  # (3,)
    f1: torch.Tensor  # ()
    finished: torch.Tensor  # (T, N)

    @classmethod
    def zeros(cls, steps: int, n: int, device: torch.device) -> RolloutTally:
        nan = torch.full((steps, n), float("nan"), device=device)
        terms = torch.zeros(len(REWARD_TERMS), dtype=torch.float64, device=device)
        return cls(terms, torch.zeros((), device=device), nan)


def record_step(
    storage: RolloutStorage, cursor: EnvCursor, t: int, g: slice, out: dict[str, torch.Tensor],
    method: Method | None, tally: RolloutTally,
) -> None:  # fmt: skip
    """Store step ``t`` of env rows ``g`` and advance the cursor. An env that ended auto-resets:
    the last transition of its episode is (s_T-1, s_T), never (s_T-1, s_0 of the next episode)."""
    done, reward = out["done"], out["reward"].float()
    storage.r_task[t, g], storage.dones[t, g] = reward, done.float()
    if cursor.phi is not None:
        phi_next = out["apr_features"].float()
        storage.phi[t, g], storage.phi_next[t, g] = cursor.phi[g], phi_next
        cursor.phi[g] = torch.where(done[:, None, None], out["reset_apr_features"].float(), phi_next)
    if method is not None and method.step_keys:
        storage.r_aux[t, g] = method.step_reward({k: out[k] for k in method.step_keys})
    tally.terms += torch.stack([out[f"reward_{k}"].sum() for k in REWARD_TERMS]).to(tally.terms)
    tally.f1 += step_key_f1(out["key_activation"], out["goal_keys"]).sum()
    ep_return = cursor.ep_return[g] + reward
    tally.finished[t, g] = torch.where(done, ep_return, float("nan"))
    cursor.ep_return[g] = torch.where(done, 0.0, ep_return)
    cursor.obs[g] = out["obs"].float()


def row_groups(num_envs: int, groups: int) -> list[slice]:
    """``groups`` contiguous, near-equal row slices covering 0..num_envs-1 (fewer if N < groups)."""
    bounds = np.linspace(0, num_envs, max(1, min(groups, num_envs)) + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


@torch.inference_mode()
def batched_values(agent: ActorCritic, obs: torch.Tensor, device: torch.device) -> torch.Tensor:
    """V(obs) of (..., obs_dim) observations in chunks on the networks' ``device``, returned where
    ``obs`` lives."""
    flat = obs.reshape(-1, obs.shape[-1])
    out = [agent.value(c.to(device)).to(obs.device) for c in flat.split(CRITIC_CHUNK)]
    return torch.cat(out).reshape(obs.shape[:-1])


@torch.inference_mode()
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
    """Fill ``storage`` (on the cursor's device) with T = storage.num_steps steps of every env
    (module docstring); advances ``cursor``. ``method.step_reward`` gives r_aux per step when the
    method has ``step_keys``. Stops early, with ``interrupted``, when ``stop()`` turns true."""
    n, steps = cursor.obs.shape[0], storage.num_steps
    keys = method.step_keys if method is not None else ()
    env_steps = EnvSteps(envs, cfg.run.rollout_groups, keys, cfg.policy.clip_action)
    tally = RolloutTally.zeros(steps, n, cursor.obs.device)

    def act(t: int, g: slice) -> None:
        action, logp = agent.sample(cursor.obs[g].to(device))
        here = storage.obs.device  # the storage's (host envs: the CPU, whatever the networks' device)
        storage.obs[t, g], storage.actions[t, g], storage.logp[t, g] = (
            cursor.obs[g],
            action.to(here),
            logp.to(here),
        )
        env_steps.start(g, action)

    # The policy forward on a few observations is tiny: one torch thread leaves the cores to the
    # env workers (idle OpenMP threads spin and steal their CPU); the updates use them all.
    torch_threads = torch.get_num_threads()
    if not envs.on_device:
        torch.set_num_threads(1)
    sent, interrupted = -1, False
    try:
        for t in range(steps):
            if stop():
                interrupted = True
                break
            for g in env_steps.groups:  # group g's step t-1 is collected, then its step t is started
                if t > 0:
                    record_step(storage, cursor, t - 1, g, env_steps.finish(g), method, tally)
                act(t, g)
            sent = t
        if sent >= 0:
            for g in env_steps.groups:
                record_step(storage, cursor, sent, g, env_steps.finish(g), method, tally)
    except Exception:
        if not stop():  # the workers died of the same Ctrl-C otherwise
            raise
        interrupted = True
    finally:
        torch.set_num_threads(torch_threads)
    returns = tally.finished[~torch.isnan(tally.finished)].tolist()
    if interrupted:
        return RolloutStats(torch.zeros(n), {}, 0.0, returns, interrupted=True)
    storage.values[:] = batched_values(agent, storage.obs, device)
    next_value = batched_values(agent, cursor.obs, device)
    count = steps * n
    terms = (tally.terms / count).tolist()  # the rollout's only host transfers
    return RolloutStats(
        next_value, dict(zip(REWARD_TERMS, terms, strict=True)), float(tally.f1) / count, returns
    )
