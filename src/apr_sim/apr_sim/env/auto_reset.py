"""Termination and auto-reset: one definition for one env and for a batch of worlds.

An episode terminates after the song's last control step (``advance``). A vectorised backend
(``VecPianoEnv``'s workers per env, ``WarpPianoEnv`` for all its worlds at once) then resets a
finished env inside the same ``step`` call (``finish_step``): the returned observation is the
new episode's first, ``final_observation`` holds the terminal one, ``reset_apr_features`` the new
episode's first Φ (the step's own Φ where nothing was reset: a collector takes Φ(s_t+1) from
there without a branch), and ``done`` flags those rows (gymnasium's vector-env convention).

Written for python scalars (one env) and torch tensors or numpy arrays (a batch).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from apr_sim.env.observation import copy_of


def advance(t: Any, num_steps: int) -> tuple[Any, Any, Any]:
    """After step ``t`` of ``num_steps``: (the next step's index, terminated, the table row the next
    observation reads, which stays on the last row once the song has ended)."""
    nxt = t + 1
    terminated = nxt >= num_steps
    row = min(nxt, num_steps - 1) if isinstance(nxt, int) else nxt.clip(max=num_steps - 1)
    return nxt, terminated, row


def _select(mask: Any, where_true: Any, where_false: Any) -> Any:
    """Rows of ``where_true`` where ``mask`` (a batch's leading axis), else of ``where_false``."""
    if getattr(mask, "ndim", 0) == 0:  # one env
        return where_true if bool(mask) else where_false
    shape = tuple(mask.shape) + (1,) * (where_true.ndim - mask.ndim)
    if hasattr(mask, "new_empty"):  # torch
        import torch

        return torch.where(mask.reshape(shape), where_true, where_false)
    import numpy as np

    return np.where(mask.reshape(shape), where_true, where_false)


def finish_step(
    obs: Any, apr_features: Any, terminated: Any, truncated: Any, reset: Callable[[Any], tuple[Any, Any]]
) -> dict[str, Any]:
    """The auto-reset contract (module docstring) on one step's terminal ``obs`` and Φ.

    ``terminated``/``truncated``: bools (one env) or (N,) bool arrays. ``reset(done)`` resets the
    envs in ``done`` and returns (observation, Φ) for every row (rows outside ``done`` may hold
    anything); it is called only when some env is done. Returns ``done``, ``obs``,
    ``final_observation`` and ``reset_apr_features``.
    """
    done = terminated | truncated
    out = {
        "done": done,
        "final_observation": obs,
        "obs": copy_of(obs),  # distinct arrays: a caller may write into one
        "reset_apr_features": copy_of(apr_features),
    }
    if bool(done.any() if getattr(done, "ndim", 0) else done):
        reset_obs, reset_phi = reset(done)
        out["obs"] = _select(done, reset_obs, obs)
        out["reset_apr_features"] = _select(done, reset_phi, apr_features)
    return out
