"""Task reward r^G = r_key + r_sustain + r_forearm (paper Eq. task_reward, RoboPianist's terms)."""

from __future__ import annotations

import math
from typing import Any, Final

import numpy as np

KEY_CLOSE_ENOUGH: Final[float] = 0.05  # a key counts as fully down within 5 % of its travel
TOLERANCE_MARGIN: Final[float] = 10 * KEY_CLOSE_ENOUGH  # 0.5
VALUE_AT_MARGIN: Final[float] = 0.1
FOREARM_REWARD: Final[float] = 0.5
_SCALE_AT_MARGIN: Final[float] = float(np.sqrt(-2.0 * np.log(VALUE_AT_MARGIN)))  # the default's, once


def gaussian_tolerance(
    x: Any,
    bounds: tuple[float, float] = (0.0, KEY_CLOSE_ENOUGH),
    margin: float = TOLERANCE_MARGIN,
    value_at_margin: float = VALUE_AT_MARGIN,
) -> Any:
    """1 inside ``bounds``; outside, exp(-½ (s·d/margin)²) of the distance d to the nearer bound,
    s = √(-2 ln value_at_margin), so it equals ``value_at_margin`` one margin past a bound (the
    shape of RoboPianist's and PianoMime's tolerance rewards; our own implementation).

    The one definition for every caller: a float (the sustain term), numpy arrays (the CPU env's key
    term; anything array-like is read as float64) and torch tensors, whose dtype and device it keeps
    (the Warp env's rewards, PianoMime's fingertip tracking in ``apr_learning``). Written with
    operators only, so one expression, evaluated in the same order, serves all three.
    """
    if margin <= 0 or not 0.0 < value_at_margin < 1.0:
        raise ValueError(f"need margin > 0 and 0 < value_at_margin < 1, got {margin}, {value_at_margin}")
    if not isinstance(x, float) and not hasattr(x, "exp"):  # a tensor has .exp(); numpy arrays do not
        x = np.asarray(x, dtype=np.float64)
    lo, hi = bounds
    dist = ((lo - x) * (x < lo) + (x - hi) * (x > hi)) / margin  # (lo - x)·1 + (x - hi)·0: exact
    scale = (
        _SCALE_AT_MARGIN
        if value_at_margin == VALUE_AT_MARGIN
        else math.sqrt(-2.0 * math.log(value_at_margin))
    )
    z = -0.5 * (dist * scale) ** 2
    if isinstance(z, float):
        return math.exp(z)
    return z.exp() if hasattr(z, "exp") else np.exp(z)


def _array(x: Any, dtype: Any = None) -> Any:
    """``x`` as it is if it is a tensor (it has ``.exp``), else a numpy array."""
    return x if hasattr(x, "exp") else np.asarray(x, dtype=dtype)


def key_press_reward(goal_keys: Any, key_state: Any, key_active: Any, divisor: Any = None) -> Any:
    """r_key: 0.5 · mean tolerance(goal − state) over target keys + 0.5 · [no non-target key active].

    ``goal_keys`` bool/0-1, ``key_state`` depression in [0, 1], ``key_active`` bool, each (88,) for
    one env (a float back) or (..., 88) for a batch, numpy or torch (the Warp env's). A step with
    no target keys earns only the false-positive half. One expression for all of them.
    ``divisor``: the number of target keys, 1 where none, if the caller has it
    (``SongTables.goal_key_divisor``); counted here otherwise.
    """
    goal_keys = _array(goal_keys)
    on = goal_keys if goal_keys.dtype == bool else goal_keys > 0.5  # numpy's bool (torch's: compared)
    tol = gaussian_tolerance(1.0 - _array(key_state, np.float64))
    if divisor is None:
        targets = on.sum(-1)
        divisor = targets + (targets == 0)
    on_target = (tol * on).sum(-1) / divisor  # 0 where there is no target
    wrong = (_array(key_active, bool) & ~on).any(-1)
    reward = 0.5 * on_target + 0.5 * ~wrong
    return float(reward) if getattr(reward, "ndim", 0) == 0 else reward


def sustain_reward(goal_sustain: Any, sustain_state: Any) -> Any:
    """r_sustain: tolerance(goal − pedal) with the key-press bounds and margin. The env passes the
    pedal's on/off activation (state ≥ 0.5), as RoboPianist does
    (``robopianist/suite/tasks/piano_with_shadow_hands.py``: ``sustain_activation``). Floats for one
    env, arrays or tensors for a batch."""
    if getattr(goal_sustain, "ndim", 0) == 0 and getattr(sustain_state, "ndim", 0) == 0:  # one env
        return gaussian_tolerance(float(goal_sustain) - float(sustain_state))
    # a batch; an activation given as bools counts 0 / 1 (`* 1.0`: a bool tensor has no `-`)
    return gaussian_tolerance(_array(goal_sustain) - _array(sustain_state) * 1.0)


def forearm_reward(forearms_collide: Any) -> Any:
    """r_forearm: 0.5 while the two forearms do not collide, else 0 (a bool, or a batch of them)."""
    if isinstance(forearms_collide, bool | np.bool_):
        return 0.0 if forearms_collide else FOREARM_REWARD
    reward = FOREARM_REWARD * ~_array(forearms_collide, bool)
    return reward.double() if hasattr(reward, "double") else reward  # a tensor: float64 as the others


def task_reward(terms: dict[str, float]) -> float:
    """r^G = r_key + r_sustain + r_forearm."""
    return float(terms["key"] + terms["sustain"] + terms["forearm"])
