"""Songs → goal piano rolls at the control rate (88 keys + sustain) and lookahead windows."""

from __future__ import annotations

import math

import numpy as np
from apr_hand.constants import CONTROL_DT

from apr_sim.world.piano_geometry import NUM_KEYS
from apr_sim.world.songs.song import Song

ROLL_DIM = NUM_KEYS + 1  # 88 keys + sustain
SUSTAIN_COLUMN = NUM_KEYS
LOOKAHEAD = 10


def num_steps(song: Song, control_dt: float = CONTROL_DT) -> int:
    """Control steps covering the song (its demonstration's length when it has one)."""
    if song.demonstration is not None and math.isclose(song.demonstration.dt, control_dt):
        return song.demonstration.num_steps
    return max(1, math.ceil(song.duration / control_dt - 1e-9))


def _frames(start: float, end: float, dt: float) -> tuple[int, int]:
    s = round(start / dt)
    return s, max(round(end / dt), s + 1)  # every note lasts at least one step


def goal_roll(song: Song, control_dt: float = CONTROL_DT) -> np.ndarray:
    """(T, 89) float32: 1 where a key (or, column 88, the sustain pedal) should be down at step t.

    Step t covers [t·dt, (t+1)·dt); onsets/offsets round to the nearest step. When a key is struck
    again on the very step its previous note ends, that note is cut one step short, so the key is
    released (and can re-sound) in between.
    """
    T = num_steps(song, control_dt)
    roll = np.zeros((T, ROLL_DIM), dtype=np.float32)
    spans: dict[int, list[tuple[int, int]]] = {}
    for n in song.notes:
        spans.setdefault(n.key, []).append(_frames(n.start, n.end, control_dt))
    for key, fs in spans.items():
        fs.sort()
        for i, (s, e) in enumerate(fs):
            if i + 1 < len(fs) and fs[i + 1][0] <= e and e - s > 1:
                e = max(s + 1, min(e, fs[i + 1][0]) - 1)
            roll[s:e, key] = 1.0
    for a, b in song.sustain:
        s, e = _frames(a, b, control_dt)
        roll[s:e, SUSTAIN_COLUMN] = 1.0
    return roll


def goal_window(roll: np.ndarray, t: int, lookahead: int = LOOKAHEAD) -> np.ndarray:
    """(lookahead + 1, 89): roll rows t … t + lookahead, zeros past the song's end."""
    out = np.zeros((lookahead + 1, roll.shape[1]), dtype=roll.dtype)
    rows = roll[max(t, 0) : t + lookahead + 1]
    out[: rows.shape[0]] = rows
    return out
