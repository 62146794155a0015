"""Where the live mirror puts the sim forearms: tracked wrist positions → forearm slide targets.

The calibration is the "hands resting on the keys" pose: both hands held still for a moment where
the player would rest them on a keyboard (a table works). From then on each hand's forearm slide
target is its rest slide position plus the wrist's displacement since the calibration, turned into
the keyboard frame and scaled:

    target = clip(rest + scale · K · Rz(−θ) · (p − p_cal), the world's slide ranges)

* ``p``, ``p_cal``: the wrist now and at calibration, REP-103 axes of the tracking frame (x forward,
  y left, z up: what ``apr_msgs/HandSkeleton`` carries);
* ``θ``: the player's heading at calibration, from the line through both wrists (``heading_from_wrists``);
  ``Rz(−θ)`` turns a displacement into the player's body axes (x forward, y left, z up);
* ``K = diag(−1, −1, 1)``: body axes → the keyboard (world) frame of the scene, where the player sits at
  +x facing −x, so "forward" is −x and "left" is −y (``apr_sim.world.scene``);
* ``rest``: the slide position (m, relative to the mount) the calibration pose maps to.

Pure numpy; the node (``apr_sim.serve.hand_mirror``) keeps the state.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import lru_cache
from typing import Final

import numpy as np
from apr_hand.spec import FOREARM_JOINTS, SIDES, Side

from apr_sim.world.forearm import DEFAULT_FOREARM_SLIDES, slide_ranges

# Body axes (x forward, y left, z up) → the scene's keyboard frame (player at +x facing −x).
BODY_TO_KEYBOARD: Final[np.ndarray] = np.diag([-1.0, -1.0, 1.0])
# Below this horizontal wrist separation the heading is not measurable: the frame's own is used.
MIN_HEADING_BASELINE_M: Final[float] = 0.08


@lru_cache(maxsize=8)
def slide_bounds(side: Side, slides: str = DEFAULT_FOREARM_SLIDES) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) (3,) of ``side``'s forearm slides tx, ty, tz (m, relative to the mount); cached,
    read-only (``forearm_target`` clips with them every control tick)."""
    ranges = slide_ranges(side, slides)
    bounds = tuple(np.array([ranges[j][k] for j in FOREARM_JOINTS]) for k in (0, 1))
    for b in bounds:
        b.setflags(write=False)
    return bounds


class CalibrationError(ValueError):
    """A calibration that cannot be taken (the message says what is missing)."""


def rot_z(angle: float) -> np.ndarray:
    """3×3 rotation by ``angle`` rad about +z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def heading_from_wrists(left: np.ndarray, right: np.ndarray) -> float:
    """The player's heading θ (rad, about +z of the tracking frame; 0 = facing +x) from both wrists.

    The player's right-hand direction is the horizontal line left wrist → right wrist; facing is that
    turned +90° about z. Facing +x with the left hand at +y gives 0. Raises ``CalibrationError`` when
    the wrists are closer than ``MIN_HEADING_BASELINE_M`` horizontally.
    """
    r = np.asarray(right, dtype=float)[:2] - np.asarray(left, dtype=float)[:2]
    if not np.all(np.isfinite(r)) or np.linalg.norm(r) < MIN_HEADING_BASELINE_M:
        raise CalibrationError(
            f"wrists {np.linalg.norm(r):.3f} m apart: hold both hands apart (shoulder width) to calibrate"
        )
    return float(np.arctan2(r[0], -r[1]))


def keyboard_offset(delta: np.ndarray, heading: float, scale: float) -> np.ndarray:
    """A wrist displacement in the tracking frame → the forearm displacement in the keyboard frame."""
    return scale * (BODY_TO_KEYBOARD @ rot_z(-heading) @ np.asarray(delta, dtype=float))


@dataclass(frozen=True)
class Calibration:
    """The "hands resting on the keys" pose.

    Attributes:
        wrist: side → (3,) mean wrist position at calibration (tracking frame, m).
        heading: the player's heading θ (rad) at calibration.
    """

    wrist: dict[Side, np.ndarray]
    heading: float

    @classmethod
    def from_wrists(cls, wrists: dict[Side, np.ndarray], use_hands_heading: bool = True) -> Calibration:
        """Calibrate on both hands' resting wrists; the heading from them (else 0: facing the frame's +x)."""
        missing = [s for s in SIDES if s not in wrists]
        if missing:
            raise CalibrationError(f"no resting pose of the {' and '.join(missing)} hand")
        heading = 0.0
        if use_hands_heading:
            heading = heading_from_wrists(wrists["left"], wrists["right"])
        return cls({s: np.asarray(wrists[s], dtype=float).copy() for s in SIDES}, heading)


def forearm_target(
    wrist: np.ndarray,
    side: Side,
    calibration: Calibration,
    rest: np.ndarray,
    scale: float,
    slides: str = DEFAULT_FOREARM_SLIDES,
) -> np.ndarray:
    """Forearm slide targets (tx, ty, tz; m, relative to the mount) for a wrist position, clipped to
    the ranges of ``slides`` (``apr_sim.world.forearm``)."""
    offset = keyboard_offset(
        np.asarray(wrist, dtype=float) - calibration.wrist[side], calibration.heading, scale
    )
    return np.clip(np.asarray(rest, dtype=float) + offset, *slide_bounds(side, slides))


def rate_limit(previous: np.ndarray, target: np.ndarray, max_step: float) -> np.ndarray:
    """Move from ``previous`` toward ``target`` by at most ``max_step`` (Euclidean): no jumps."""
    prev, tgt = np.asarray(previous, dtype=float), np.asarray(target, dtype=float)
    step = tgt - prev
    dist = float(np.linalg.norm(step))
    if dist <= max_step or dist == 0.0:
        return tgt.copy()
    return prev + step * (max_step / dist)


class StillnessWindow:
    """The last ``duration`` s of one wrist's positions; ``resting()`` gives their mean once the wrist
    has been tracked that long without moving more than ``tolerance`` m from it (else None)."""

    def __init__(self, duration: float, tolerance: float) -> None:
        if duration <= 0 or tolerance <= 0:
            raise ValueError(f"duration and tolerance must be > 0, got {duration}, {tolerance}")
        self.duration, self.tolerance = float(duration), float(tolerance)
        self._samples: deque[tuple[float, np.ndarray]] = deque()

    def add(self, t: float, position: np.ndarray) -> None:
        """One tracked wrist position at time ``t`` (s, monotonic)."""
        self._samples.append((float(t), np.asarray(position, dtype=float).copy()))
        while len(self._samples) > 2 and self._samples[1][0] <= t - self.duration:
            self._samples.popleft()

    def clear(self) -> None:
        """Forget every sample (tracking lost: the window starts again)."""
        self._samples.clear()

    def resting(self) -> np.ndarray | None:
        """The mean position if the window spans ``duration`` and stayed within ``tolerance``."""
        if len(self._samples) < 2 or self._samples[-1][0] - self._samples[0][0] < self.duration:
            return None
        p = np.stack([s[1] for s in self._samples])
        mean = p.mean(axis=0)
        if float(np.linalg.norm(p - mean, axis=1).max()) > self.tolerance:
            return None
        return mean
