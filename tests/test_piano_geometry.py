"""Tests of apr_sim.world.piano_geometry: key layout, dimensions, travel, activation, Stan_1 placement."""

from __future__ import annotations

import math

import numpy as np
import pytest
from apr_sim.world import piano_geometry as pg


def test_key_counts_and_names() -> None:
    assert pg.NUM_KEYS == 88 and len(pg.WHITE_KEYS) == 52 and len(pg.BLACK_KEYS) == 36
    assert not pg.is_black(0) and pg.is_black(1) and not pg.is_black(2)  # A0, A#0, B0
    assert not pg.is_black(87)  # C8
    assert pg.midi_to_key(60) == 39 and not pg.is_black(39)  # middle C
    assert pg.key_to_midi(0) == 21 and pg.key_to_midi(87) == 108
    # One octave from C4: C C# D D# E F F# G G# A A# B
    octave = [pg.is_black(pg.midi_to_key(60 + i)) for i in range(12)]
    assert octave == [False, True, False, True, False, False, True, False, True, False, True, False]


@pytest.mark.parametrize("bad", [-1, 88, 1000])
def test_bad_key_index(bad: int) -> None:
    with pytest.raises(pg.KeyIndexError, match="0..87"):
        pg.key_center(bad)


def test_bad_midi_pitch() -> None:
    with pytest.raises(pg.KeyIndexError, match="off the 88-key piano"):
        pg.midi_to_key(20)


def test_white_keys_tile_the_keyboard() -> None:
    y = pg.KEY_CENTERS[pg.WHITE_KEYS, 1]
    # tol[any-x86] (block): float64 sums of mm-scale constants: ~1e-16 relative ≪ rel 1e-7 / 1e-9
    np.testing.assert_allclose(np.diff(y), pg.WHITE_KEY_WIDTH + pg.WHITE_KEY_GAP)
    assert math.isclose(y[0] - pg.WHITE_KEY_WIDTH / 2, -pg.PIANO_LENGTH / 2)
    assert math.isclose(y[-1] + pg.WHITE_KEY_WIDTH / 2, pg.PIANO_LENGTH / 2)
    assert np.all(np.diff(pg.KEY_CENTERS[:, 1]) > 0)  # pitch increases along +y
    assert np.all(pg.KEY_CENTERS[pg.WHITE_KEYS, 2] == pg.WHITE_KEY_HEIGHT)
    np.testing.assert_allclose(pg.KEY_CENTERS[pg.BLACK_KEYS, 2], pg.WHITE_KEY_HEIGHT + 0.0125)


def test_black_keys_straddle_their_white_neighbours() -> None:
    for k in pg.BLACK_KEYS:
        lo, hi = pg.key_y_range(int(k))
        below, above = pg.key_y_range(int(k) - 1), pg.key_y_range(int(k) + 1)
        assert below[0] < lo < below[1] and above[0] < hi < above[1]
        # A black key is shorter and shares the hinge line at the back.
        back, front = pg.key_x_range(int(k))
        # tol[any-x86]: float64 difference of two constants; isclose rel 1e-9 ≫ ulp
        assert back == pg.HINGE_X and math.isclose(front - back, pg.BLACK_KEY_LENGTH)


def test_travel_and_hinge_range() -> None:
    for k in range(88):
        # Full hinge travel moves the key's front edge down by exactly its travel.
        # tol[any-x86]: length·tan(atan(travel/length)): ~1e-16 relative ≪ rel 1e-9
        assert math.isclose(pg.key_length(k) * math.tan(pg.key_max_angle(k)), pg.key_travel(k))
        assert pg.key_travel(k) == (0.008 if pg.is_black(k) else 0.010)
    # tol[any-x86]: 3.814 is the angle rounded to 3 decimals
    assert math.isclose(math.degrees(pg.WHITE_KEY_MAX_ANGLE), 3.814, abs_tol=1e-3)


def test_activation_threshold_every_key() -> None:
    full = pg.KEY_MAX_ANGLES
    half_deg = math.radians(0.5)
    assert pg.key_activation(full).all()
    assert pg.key_activation(full - 0.99 * half_deg).all()
    assert not pg.key_activation(full - 1.01 * half_deg).any()
    assert not pg.key_activation(full / 2).any()
    assert not pg.key_activation(np.zeros(88)).any()
    # tol[any-x86] (block): float64 ratio and clip of the same constants; rtol 1e-7 ≫ ulp
    np.testing.assert_allclose(pg.normalized_key_state(full / 2), 0.5)
    np.testing.assert_allclose(pg.normalized_key_state(2 * full), 1.0)
    np.testing.assert_allclose(pg.normalized_key_state(-full), 0.0)


def test_key_at_round_trip_and_gaps() -> None:
    c = pg.KEY_CENTERS
    assert pg.key_at(c[:, 0], c[:, 1]).tolist() == list(range(88))
    targets = np.array([pg.press_point(k) for k in range(88)])
    assert pg.key_at(targets[:, 0], targets[:, 1]).tolist() == list(range(88))
    # The 1 mm gap between two white keys, in front of the black keys, is no key.
    y_gap = (c[pg.midi_to_key(64), 1] + c[pg.midi_to_key(65), 1]) / 2  # between E4 and F4
    assert pg.key_at(0.06, y_gap) == -1
    assert pg.key_at(0.2, 0.0) == -1 and pg.key_at(0.0, 0.7) == -1  # off the front / the end
    # Over the black key region, a black key wins over the white below it.
    k = pg.midi_to_key(61)
    assert pg.key_at(pg.BLACK_KEY_X, c[k, 1]) == k


def test_stan1_fingertips_lie_over_the_pressed_keys(pianomime_dir) -> None:
    """The piano is placed as RoboPianist does: PianoMime's human fingerings land on their keys."""
    checked = 0
    for side in ("left", "right"):
        a = np.load(pianomime_dir / "Stan_1" / f"Stan_1_{side}_hand_action_list.npy")
        assert a.shape[1:] == (8, 6)
        keys = a[:, 7, 1:].astype(int)  # (T, 5): fingers thumb..little
        t, f = np.nonzero(keys >= 0)
        under = pg.key_at(a[t, 0, 1 + f], a[t, 1, 1 + f])
        bad = np.flatnonzero(under != keys[t, f])
        assert bad.size == 0, f"{side}: {bad.size} presses off their key, e.g. step {t[bad[:3]]}"
        checked += t.size
    assert checked > 700  # both hands, all 537 steps
