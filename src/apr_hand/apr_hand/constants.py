"""Constants every package shares: hands, fingers, the piano's keys and the control period."""

from __future__ import annotations

from typing import Final, Literal

Side = Literal["left", "right"]
# Left first everywhere: arrays (2, ...), actions, HandSkeleton.handedness (0 = left, 1 = right).
SIDES: Final[tuple[Side, Side]] = ("left", "right")
# Thumb first, as OpenXR's joint order and PianoMime's fingertip columns have them.
FINGERS: Final[tuple[str, ...]] = ("thumb", "index", "middle", "ring", "little")

NUM_KEYS: Final[int] = 88  # a full piano, A0..C8 (RoboPianist's keyboard)
# One policy step: 20 Hz, RoboPianist's control timestep and PianoMime's demonstration rate (the
# paper's reference dataset is resampled to it as well).
CONTROL_DT: Final[float] = 0.05
