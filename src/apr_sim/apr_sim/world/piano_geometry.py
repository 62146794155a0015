"""88-key piano geometry in the world frame: key layout, dimensions, hinge travel and activation.

Pure constants and numpy functions (no MuJoCo). The numbers are RoboPianist's published piano
dimensions, and the piano sits where RoboPianist puts it (its origin at the world origin), because
PianoMime's fingertip demonstrations are expressed in that frame:

* the keyboard runs along world **y** (A0 at −y, C8 at +y); the player sits at **+x**;
* every key is hinged at its back end (x = ``HINGE_X``), rotating about +y: a positive angle moves
  the key's front (toward +x) down;
* white key tops are at z = ``WHITE_KEY_HEIGHT``, black key tops 12.5 mm higher.

Key index 0..87 ↔ MIDI pitch 21..108 (A0..C8).
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
from apr_hand.constants import NUM_KEYS

LOWEST_MIDI: Final[int] = 21  # A0 = key 0
HIGHEST_MIDI: Final[int] = LOWEST_MIDI + NUM_KEYS - 1  # C8 = key 87
NUM_WHITE_KEYS: Final[int] = 52
NUM_BLACK_KEYS: Final[int] = NUM_KEYS - NUM_WHITE_KEYS  # 36
_BLACK_PITCH_CLASSES: Final[frozenset[int]] = frozenset({1, 3, 6, 8, 10})  # C#, D#, F#, G#, A#

# Dimensions (metres). Length is along x (depth), width along y (keyboard), height along z.
WHITE_KEY_LENGTH: Final[float] = 0.15
WHITE_KEY_WIDTH: Final[float] = 0.0225
WHITE_KEY_HEIGHT: Final[float] = 0.0225
WHITE_KEY_GAP: Final[float] = 0.001  # between neighbouring white keys
WHITE_KEY_PITCH: Final[float] = WHITE_KEY_WIDTH + WHITE_KEY_GAP  # centre-to-centre
BLACK_KEY_LENGTH: Final[float] = 0.09
BLACK_KEY_WIDTH: Final[float] = 0.01
BLACK_KEY_HEIGHT: Final[float] = 0.018
BLACK_KEY_RISE: Final[float] = 0.0125  # black top above white top
WHITE_KEY_MASS: Final[float] = 0.04
BLACK_KEY_MASS: Final[float] = 0.02
PIANO_LENGTH: Final[float] = NUM_WHITE_KEYS * WHITE_KEY_WIDTH + (NUM_WHITE_KEYS - 1) * WHITE_KEY_GAP

# Placement: white keys are centred on x = 0; all keys share their back edge, where the hinge is.
WHITE_KEY_X: Final[float] = 0.0
HINGE_X: Final[float] = WHITE_KEY_X - WHITE_KEY_LENGTH / 2  # −0.075
BLACK_KEY_X: Final[float] = HINGE_X + BLACK_KEY_LENGTH / 2  # −0.03
WHITE_KEY_TOP: Final[float] = WHITE_KEY_HEIGHT
BLACK_KEY_TOP: Final[float] = WHITE_KEY_HEIGHT + BLACK_KEY_RISE
# A black key's centre lies this far (+y) from the centre of the white key just below it.
BLACK_KEY_Y_OFFSET: Final[float] = WHITE_KEY_WIDTH / 2 + WHITE_KEY_GAP

# Key bed behind the keys (a fixed box), as in RoboPianist.
BASE_LENGTH: Final[float] = 0.1
BASE_HEIGHT: Final[float] = 0.04
BASE_POS: Final[tuple[float, float, float]] = (HINGE_X - BASE_LENGTH / 2 - 0.002, 0.0, BASE_HEIGHT / 2)

# Travel, measured at the key's front edge, and the hinge range it implies.
WHITE_KEY_TRAVEL: Final[float] = 0.010
BLACK_KEY_TRAVEL: Final[float] = 0.008
WHITE_KEY_MAX_ANGLE: Final[float] = math.atan(WHITE_KEY_TRAVEL / WHITE_KEY_LENGTH)  # ≈ 3.81°
BLACK_KEY_MAX_ANGLE: Final[float] = math.atan(BLACK_KEY_TRAVEL / BLACK_KEY_LENGTH)  # ≈ 5.08°
# A key is "pressed" (sounds) when its hinge is within this angle of full travel.
ACTIVATION_THRESHOLD: Final[float] = math.radians(0.5)

# Sustain pedal: a normalised state in [0, 1]; on at or above this value.
SUSTAIN_ACTIVATION_THRESHOLD: Final[float] = 0.5


class KeyIndexError(ValueError):
    """A key index outside 0..87 or a MIDI pitch outside 21..108."""


def _check_key(key: int) -> int:
    k = int(key)
    if not 0 <= k < NUM_KEYS:
        raise KeyIndexError(f"key index must be in 0..{NUM_KEYS - 1}, got {key!r}")
    return k


def midi_to_key(pitch: int) -> int:
    """Key index (0..87) of a MIDI pitch (21..108)."""
    if not LOWEST_MIDI <= int(pitch) <= HIGHEST_MIDI:
        raise KeyIndexError(f"MIDI pitch {pitch} is off the 88-key piano ({LOWEST_MIDI}..{HIGHEST_MIDI})")
    return int(pitch) - LOWEST_MIDI


def key_to_midi(key: int) -> int:
    """MIDI pitch of a key index."""
    return _check_key(key) + LOWEST_MIDI


def is_black(key: int) -> bool:
    """Whether a key is a black (sharp) key."""
    return (_check_key(key) + LOWEST_MIDI) % 12 in _BLACK_PITCH_CLASSES


BLACK_MASK: Final[np.ndarray] = np.array([is_black(k) for k in range(NUM_KEYS)], dtype=bool)
WHITE_KEYS: Final[np.ndarray] = np.flatnonzero(~BLACK_MASK)  # 52 key indices
BLACK_KEYS: Final[np.ndarray] = np.flatnonzero(BLACK_MASK)  # 36 key indices
# For a white key: its rank among white keys; for a black key: the rank of the white key below it.
_WHITE_RANK: Final[np.ndarray] = np.cumsum(~BLACK_MASK) - 1


def _key_y(key: int) -> float:
    rank = int(_WHITE_RANK[key])
    y_white = -PIANO_LENGTH / 2 + WHITE_KEY_WIDTH / 2 + rank * WHITE_KEY_PITCH
    return y_white + BLACK_KEY_Y_OFFSET if BLACK_MASK[key] else y_white


# (88, 3): centre of each key's top face, world frame, key at rest.
KEY_CENTERS: Final[np.ndarray] = np.array(
    [
        (
            BLACK_KEY_X if BLACK_MASK[k] else WHITE_KEY_X,
            _key_y(k),
            BLACK_KEY_TOP if BLACK_MASK[k] else WHITE_KEY_TOP,
        )
        for k in range(NUM_KEYS)
    ]
)
KEY_CENTERS.setflags(write=False)
KEY_LENGTHS: Final[np.ndarray] = np.where(BLACK_MASK, BLACK_KEY_LENGTH, WHITE_KEY_LENGTH)
KEY_WIDTHS: Final[np.ndarray] = np.where(BLACK_MASK, BLACK_KEY_WIDTH, WHITE_KEY_WIDTH)
KEY_HEIGHTS: Final[np.ndarray] = np.where(BLACK_MASK, BLACK_KEY_HEIGHT, WHITE_KEY_HEIGHT)
KEY_MASSES: Final[np.ndarray] = np.where(BLACK_MASK, BLACK_KEY_MASS, WHITE_KEY_MASS)
KEY_TRAVELS: Final[np.ndarray] = np.where(BLACK_MASK, BLACK_KEY_TRAVEL, WHITE_KEY_TRAVEL)
KEY_MAX_ANGLES: Final[np.ndarray] = np.where(BLACK_MASK, BLACK_KEY_MAX_ANGLE, WHITE_KEY_MAX_ANGLE)
for _a in (KEY_LENGTHS, KEY_WIDTHS, KEY_HEIGHTS, KEY_MASSES, KEY_TRAVELS, KEY_MAX_ANGLES):
    _a.setflags(write=False)


def key_center(key: int) -> tuple[float, float, float]:
    """World (x, y, z_top) of the centre of a key's top face at rest."""
    x, y, z = KEY_CENTERS[_check_key(key)]
    return float(x), float(y), float(z)


def key_length(key: int) -> float:
    """Key length along x (m)."""
    return float(KEY_LENGTHS[_check_key(key)])


def key_width(key: int) -> float:
    """Key width along y (m)."""
    return float(KEY_WIDTHS[_check_key(key)])


def key_travel(key: int) -> float:
    """Depression of the key's front edge at full travel (m)."""
    return float(KEY_TRAVELS[_check_key(key)])


def key_max_angle(key: int) -> float:
    """Hinge angle at full travel (rad): atan(travel / length)."""
    return float(KEY_MAX_ANGLES[_check_key(key)])


def key_x_range(key: int) -> tuple[float, float]:
    """(back, front) x of a key's top face."""
    return HINGE_X, HINGE_X + key_length(key)


def key_y_range(key: int) -> tuple[float, float]:
    """(low, high) y of a key's top face."""
    y = KEY_CENTERS[_check_key(key)][1]
    half = KEY_WIDTHS[key] / 2
    return float(y - half), float(y + half)


def press_point(key: int) -> tuple[float, float, float]:
    """A good fingertip target on a key's top face: the middle of its part not covered by black keys.

    White keys: midway along the front section in front of the black keys; black keys: 2 cm behind
    their front edge (both in reach of a fingertip without touching the neighbours).
    """
    k = _check_key(key)
    _, y, z = KEY_CENTERS[k]
    if BLACK_MASK[k]:
        x = HINGE_X + BLACK_KEY_LENGTH - 0.02
    else:
        x = (HINGE_X + BLACK_KEY_LENGTH + HINGE_X + WHITE_KEY_LENGTH) / 2
    return float(x), float(y), float(z)


def key_at(x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
    """Index of the key whose top face lies under world point(s) (x, y), or −1 (broadcasts).

    Black keys sit above white keys, so a point over both belongs to the black key.
    """
    x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    lo = KEY_CENTERS[:, 1] - KEY_WIDTHS / 2
    hi = KEY_CENTERS[:, 1] + KEY_WIDTHS / 2
    xe, ye = x[..., None], y[..., None]
    over = (xe >= HINGE_X) & (xe <= HINGE_X + KEY_LENGTHS) & (ye >= lo) & (ye <= hi)  # (..., 88)
    score = over * (1 + BLACK_MASK)  # a black key wins over the white key below it
    return np.where(score.max(axis=-1) > 0, score.argmax(axis=-1), -1).astype(np.int64)


def normalized_key_state(angles: np.ndarray) -> np.ndarray:
    """Key depression in [0, 1] from the 88 hinge angles (rad): angle / max_angle, clipped."""
    return np.clip(np.asarray(angles, dtype=float) / KEY_MAX_ANGLES, 0.0, 1.0)


def key_activation(angles: np.ndarray) -> np.ndarray:
    """bool[88]: a key is active within ``ACTIVATION_THRESHOLD`` (0.5°) of its full travel."""
    return np.asarray(angles, dtype=float) >= KEY_MAX_ANGLES - ACTIVATION_THRESHOLD
