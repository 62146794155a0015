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


def key_press_reward(goal_keys: np.ndarray, key_state: np.ndarray, key_active: np.ndarray) -> float:
    """r_key: 0.5 · mean tolerance(goal − state) over target keys + 0.5 · [no non-target key active].

    ``goal_keys`` bool/0-1 (88,), ``key_state`` depression in [0, 1] (88,), ``key_active`` bool (88,).
    A step with no target keys earns only the false-positive half.
    """
    goal_keys = np.asarray(goal_keys)
    on = goal_keys if goal_keys.dtype == bool else goal_keys > 0.5
    reward = 0.0
    targets = np.flatnonzero(on)
    if targets.size:
        reward += 0.5 * float(gaussian_tolerance(1.0 - np.asarray(key_state)[targets]).mean())
    wrong = bool((np.asarray(key_active, dtype=bool) & ~on).any())
    return reward + (0.0 if wrong else 0.5)


def sustain_reward(goal_sustain: float, sustain_state: float) -> float:
    """r_sustain: tolerance(goal − pedal) with the key-press bounds and margin. The env passes the
    pedal's on/off activation (state ≥ 0.5), as RoboPianist does
    (``robopianist/suite/tasks/piano_with_shadow_hands.py``: ``sustain_activation``)."""
    return gaussian_tolerance(float(goal_sustain) - float(sustain_state))


def forearm_reward(forearms_collide: bool) -> float:
    """r_forearm: 0.5 while the two forearms do not collide, else 0."""
    return 0.0 if forearms_collide else FOREARM_REWARD


def task_reward(terms: dict[str, float]) -> float:
    """r^G = r_key + r_sustain + r_forearm."""
    return float(terms["key"] + terms["sustain"] + terms["forearm"])
