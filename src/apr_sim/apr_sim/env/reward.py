"""Task reward r^G = r_key + r_sustain + r_forearm (paper Eq. task_reward, RoboPianist's terms)."""

from __future__ import annotations

import math
from typing import Final

import numpy as np

KEY_CLOSE_ENOUGH: Final[float] = 0.05  # a key counts as fully down within 5 % of its travel
TOLERANCE_MARGIN: Final[float] = 10 * KEY_CLOSE_ENOUGH  # 0.5
VALUE_AT_MARGIN: Final[float] = 0.1
FOREARM_REWARD: Final[float] = 0.5
_SCALE_AT_MARGIN: Final = np.sqrt(-2.0 * np.log(VALUE_AT_MARGIN))  # the default's, computed once


def gaussian_tolerance(
    x: np.ndarray,
    bounds: tuple[float, float] = (0.0, KEY_CLOSE_ENOUGH),
    margin: float = TOLERANCE_MARGIN,
    value_at_margin: float = VALUE_AT_MARGIN,
) -> np.ndarray:
    """1 inside ``bounds``, a Gaussian falloff outside it that equals ``value_at_margin`` at ``margin``."""
    x = np.asarray(x, dtype=np.float64)
    lo, hi = bounds
    dist = np.where(x < lo, lo - x, np.where(x > hi, x - hi, 0.0)) / margin
    scale = (
        _SCALE_AT_MARGIN if value_at_margin == VALUE_AT_MARGIN else np.sqrt(-2.0 * np.log(value_at_margin))
    )
    return np.exp(-0.5 * (dist * scale) ** 2)


def _tolerance_scalar(x: float, lo: float = 0.0, hi: float = KEY_CLOSE_ENOUGH) -> float:
    """``gaussian_tolerance`` for one float without numpy overhead (called every step)."""
    d = (lo - x if x < lo else x - hi if x > hi else 0.0) / TOLERANCE_MARGIN
    return math.exp(0.5 * (d * d) * 2.0 * math.log(VALUE_AT_MARGIN))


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
    return _tolerance_scalar(float(goal_sustain) - float(sustain_state))


def forearm_reward(forearms_collide: bool) -> float:
    """r_forearm: 0.5 while the two forearms do not collide, else 0."""
    return 0.0 if forearms_collide else FOREARM_REWARD


def task_reward(terms: dict[str, float]) -> float:
    """r^G = r_key + r_sustain + r_forearm."""
    return float(terms["key"] + terms["sustain"] + terms["forearm"])
