"""Live note events from key activations, and the performance they make (a MIDI file kept up to date).

* ``key_edges``: two successive activation vectors → the keys that went down (note-on) and up (note-off);
* ``Performance``: the notes of a live run in seconds since its start; ``notes(until)`` closes the keys
  still held; ``save_midi`` writes them atomically (temporary file + rename), so the file on disk is
  always a complete, valid MIDI file, also when the run is killed between two saves.

The MIDI encoding (120 bpm, 480 ticks/beat, General MIDI piano) is ``apr_sim.media.audio.write_midi``'s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from apr_hand.atomic_file import atomic_write
from apr_hand.constants import NUM_KEYS

from apr_sim.media.audio import NoteEvent, write_midi
from apr_sim.world.piano_geometry import LOWEST_MIDI


def key_edges(previous: np.ndarray, current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(keys pressed, keys released) between two (88,) bool activation vectors, ascending key order."""
    prev, cur = np.asarray(previous, dtype=bool), np.asarray(current, dtype=bool)
    if prev.shape != (NUM_KEYS,) or cur.shape != (NUM_KEYS,):
        raise ValueError(f"activations must be ({NUM_KEYS},), got {prev.shape} and {cur.shape}")
    return np.flatnonzero(cur & ~prev), np.flatnonzero(prev & ~cur)


def midi_pitch(key: int) -> int:
    """MIDI note number of key 0..87 (A0 = 21)."""
    if not 0 <= int(key) < NUM_KEYS:
        raise ValueError(f"key must be in 0..{NUM_KEYS - 1}, got {key}")
    return LOWEST_MIDI + int(key)


@dataclass
class Performance:
    """Notes of a live run: ``press``/``release`` keys at times (s since the run's start)."""

    velocity: int = 80
    finished: list[NoteEvent] = field(default_factory=list)
    held: dict[int, float] = field(default_factory=dict)  # key → onset time

    def press(self, key: int, t: float) -> bool:
        """A key went down at ``t``; False (ignored) if it was already held."""
        key = int(key)
        midi_pitch(key)
        if key in self.held:
            return False
        self.held[key] = float(t)
        return True

    def release(self, key: int, t: float) -> bool:
        """A key came up at ``t``; False (ignored) if it was not held."""
        start = self.held.pop(int(key), None)
        if start is None:
            return False
        self.finished.append(NoteEvent(int(key), start, max(float(t), start), self.velocity))
        return True

    def notes(self, until: float) -> list[NoteEvent]:
        """Every note so far, the held ones ending at ``until``, sorted by start then key."""
        out = self.finished + [NoteEvent(k, s, max(until, s), self.velocity) for k, s in self.held.items()]
        return sorted(out, key=lambda n: (n.start, n.key))


def save_midi(notes: list[NoteEvent], path: str | Path) -> Path:
    """Write ``notes`` to ``path`` atomically: a complete file replaces the old one, or nothing changes."""
    return atomic_write(path, lambda tmp: write_midi(notes, tmp))
