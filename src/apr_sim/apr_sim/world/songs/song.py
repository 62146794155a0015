"""Song, Note and Demonstration dataclasses and the songs package's errors."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from apr_sim.world.piano_geometry import NUM_KEYS

Hand = Literal["left", "right"]
DEMO_DT: float = 0.05  # PianoMime demonstrations are sampled at 20 Hz


class SongError(ValueError):
    """Base class of the songs package's errors."""


class UnknownSongError(SongError, LookupError):
    """No song of that name (or an ambiguous prefix); the message lists what was found and where."""


class SongFormatError(SongError):
    """A song file exists but is malformed (corrupt MIDI, wrong npy shape, no notes…)."""


@dataclass(frozen=True)
class Note:
    """One note: piano key (0..87), onset/offset in seconds, MIDI velocity, and the playing hand."""

    key: int
    start: float
    end: float
    velocity: int = 80
    hand: Hand | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.key < NUM_KEYS:
            raise SongFormatError(f"note key {self.key} outside 0..{NUM_KEYS - 1}")
        if not (np.isfinite(self.start) and np.isfinite(self.end)) or self.end < self.start:
            raise SongFormatError(f"note on key {self.key} has bad times start={self.start}, end={self.end}")
        if self.hand not in ("left", "right", None):
            raise SongFormatError(f"note hand must be 'left', 'right' or None, got {self.hand!r}")


@dataclass(frozen=True)
class Demonstration:
    """Human fingertip demonstrations (PianoMime), world frame, sampled every ``dt`` seconds.

    Attributes:
        fingertips: (T, 2, 5, 3) float — [left, right] × thumb..little × xyz.
        wrists: (T, 2, 3) float.
        fingering: (T, 2, 5) int — the key (0..87) each finger presses at that step, or −1.
        dt: sample period (s).
    """

    fingertips: np.ndarray
    wrists: np.ndarray
    fingering: np.ndarray
    dt: float = DEMO_DT

    def __post_init__(self) -> None:
        t = self.fingertips.shape[0]
        if (
            self.fingertips.shape != (t, 2, 5, 3)
            or self.wrists.shape != (t, 2, 3)
            or self.fingering.shape != (t, 2, 5)
        ):
            raise SongFormatError(
                "demonstration shapes must be fingertips (T,2,5,3), wrists (T,2,3), fingering (T,2,5); got "
                f"{self.fingertips.shape}, {self.wrists.shape}, {self.fingering.shape}"
            )

    @property
    def num_steps(self) -> int:
        """Number of samples T."""
        return int(self.fingertips.shape[0])


@dataclass(frozen=True)
class Song:
    """A piece to play: its notes (sorted by onset), sustain-pedal intervals and optional demonstration.

    ``source`` says where it came from (a file path, ``builtin``…).
    """

    name: str
    notes: list[Note]
    sustain: list[tuple[float, float]] = field(default_factory=list)
    demonstration: Demonstration | None = None
    source: str = ""

    @property
    def duration(self) -> float:
        """Seconds until the last note, pedal release or demonstration sample ends."""
        ends = [n.end for n in self.notes] + [e for _, e in self.sustain]
        if self.demonstration is not None:
            ends.append(self.demonstration.num_steps * self.demonstration.dt)
        return float(max(ends, default=0.0))

    def hands(self) -> set[Hand]:
        """The hands that play at least one note."""
        return {n.hand for n in self.notes if n.hand is not None}
