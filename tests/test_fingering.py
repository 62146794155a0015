"""Automatic fingering and the demonstrator trajectories d_t built from it or from PianoMime data."""

from __future__ import annotations

import numpy as np
import pytest
from apr_sim.world.fingering import FingeringError, StepNote, assign_hands, plan_fingering
from apr_sim.world.piano_geometry import BLACK_KEY_TOP, KEY_CENTERS, WHITE_KEY_TOP, key_at, midi_to_key
from apr_sim.world.trajectories import (
    STEP_DIM,
    TrajectoryConfig,
    demonstration_offset,
    fingertip_heights,
    planned_trajectory,
    song_trajectory,
    trajectory_window,
)

C4 = midi_to_key(60)


def _scale(start_key: int, n: int, hand: str = "right", step: int = 4) -> list[StepNote]:
    whites = [k for k in range(start_key, 88) if KEY_CENTERS[k, 2] == WHITE_KEY_TOP][:n]
    return [StepNote(k, i * step, i * step + step - 1, hand) for i, k in enumerate(whites)]


def test_five_note_scale_uses_five_fingers_in_order():
    notes = _scale(C4, 5)
    fingering, _ = plan_fingering(notes, 20)
    used = [int(np.flatnonzero(fingering[n.start, 1] == n.key)[0]) for n in notes]
    assert used == [0, 1, 2, 3, 4]  # C-position: thumb .. little
    assert (fingering[:, 0] < 0).all()  # the left hand has nothing to do


def test_left_hand_is_mirrored():
    notes = _scale(C4 - 12, 5, hand="left")
    fingering, _ = plan_fingering(notes, 20)
    used = [int(np.flatnonzero(fingering[n.start, 0] == n.key)[0]) for n in notes]
    assert used == [4, 3, 2, 1, 0]  # ascending on the left hand: little .. thumb


def test_chord_gets_distinct_fingers_and_every_note_is_fingered():
    chord = [StepNote(k, 0, 5, "right") for k in (C4, C4 + 4, C4 + 7)]  # C E G
    fingering, _ = plan_fingering(chord, 8)
    for n in chord:
        assert ((fingering[:5, 1] == n.key).sum(axis=1) == 1).all()
    pressed = fingering[0, 1][fingering[0, 1] >= 0]
    assert sorted(pressed.tolist()) == [C4, C4 + 4, C4 + 7]


def test_repeated_note_lifts_in_between():
    notes = [StepNote(C4, 0, 4, "right"), StepNote(C4, 4, 8, "right")]
    fingering, _ = plan_fingering(notes, 10)
    finger = int(np.flatnonzero(fingering[0, 1] == C4)[0])
    assert fingering[3, 1, finger] == -1 and fingering[4, 1, finger] == C4


def test_hand_split_and_errors():
    assert assign_hands([StepNote(10, 0, 1), StepNote(60, 0, 1)]) == ["left", "right"]
    with pytest.raises(FingeringError, match="6 notes"):
        plan_fingering([StepNote(C4 + i, 0, 2, "right") for i in range(6)], 4)
    with pytest.raises(FingeringError, match="hand"):
        assign_hands([StepNote(10, 0, 1, "middle")])


def test_heights_press_below_key_top_and_hover_above_black_keys():
    cfg = TrajectoryConfig()
    fingering = np.full((6, 2, 5), -1)
    fingering[2:4, 1, 1] = C4
    z = fingertip_heights(fingering, cfg)
    # tol[any-x86] (block): float64 sums of two constants; approx rel 1e-6 ≫ ulp
    assert z[2, 1, 1] == pytest.approx(WHITE_KEY_TOP - cfg.press_depth)
    assert z[1, 1, 1] == pytest.approx(WHITE_KEY_TOP + cfg.approach_height)  # approach
    assert z[4, 1, 1] == pytest.approx(WHITE_KEY_TOP + cfg.approach_height)  # release
    assert z[0, 1, 1] == z[5, 1, 1] == pytest.approx(WHITE_KEY_TOP + cfg.hover_height)
    assert WHITE_KEY_TOP + cfg.hover_height > BLACK_KEY_TOP
    assert z[0, 0, 0] > BLACK_KEY_TOP


def test_planned_trajectory_puts_pressing_fingertips_over_their_key():
    notes = _scale(C4, 8) + [StepNote(C4 + 1, 40, 44, "right")]  # + a black key
    targets, fingering = planned_trajectory(notes, 50)
    assert targets.shape == (50, 12, 3) and targets.size == 50 * STEP_DIM
    tips = targets.reshape(50, 2, 6, 3)[:, :, 1:]
    t, h, f = np.nonzero(fingering >= 0)
    assert len(t) > 0
    np.testing.assert_array_equal(key_at(tips[t, h, f, 0], tips[t, h, f, 1]), fingering[t, h, f])
    # Smooth: hovering fingertips never jump more than a few centimetres between steps.
    assert np.abs(np.diff(tips[..., 1], axis=0)).max() < 0.08


def test_window_pads_with_last_step():
    targets = np.arange(5 * 12 * 3, dtype=float).reshape(5, 12, 3)
    w = trajectory_window(targets, 3, 10)
    assert w.shape == (11, 12, 3)
    np.testing.assert_array_equal(w[0], targets[3])
    np.testing.assert_array_equal(w[2:], np.broadcast_to(targets[4], (9, 12, 3)))


def test_stan_demonstration_is_aligned_and_used(pianomime_dir):
    from apr_sim.world.songs import goal_roll, load_song, num_steps

    song = load_song("stan", songs_dir=pianomime_dir)
    goal = goal_roll(song)[:, :88] > 0.5
    demo = song.demonstration
    assert demonstration_offset(demo.fingering, goal) == 1  # Stan_1's fingering lags its MIDI a step
    # A planted shift is recovered.
    shifted = np.concatenate([np.full((2, 2, 5), -1), demo.fingering])
    assert demonstration_offset(shifted, goal) == 3
    targets, fingering = song_trajectory(song, num_steps(song), 0.05)
    np.testing.assert_array_equal(fingering[:-1], demo.fingering[1:])
    tips = targets.reshape(-1, 2, 6, 3)[:, :, 1:]
    t, h, f = np.nonzero(fingering >= 0)
    # Human fingertip y kept (snapped onto the key's centre line), heights from the key geometry.
    # tol[any-x86]: copied key-centre values: exact
    np.testing.assert_allclose(tips[t, h, f, 1], KEY_CENTERS[fingering[t, h, f], 1])
    assert (tips[t, h, f, 2] < KEY_CENTERS[fingering[t, h, f], 2]).all()


def test_unreachable_chord_is_split_between_hands():
    # E4 + G5 (1.5 octaves) both labelled right: beyond one hand's span, so E4 goes left.
    notes = [StepNote(midi_to_key(64), 0, 6, "right"), StepNote(midi_to_key(79), 0, 6, "right")]
    assert assign_hands(notes) == ["left", "right"]
    # Within the span nothing moves.
    notes = [StepNote(midi_to_key(64), 0, 6, "right"), StepNote(midi_to_key(72), 0, 6, "right")]
    assert assign_hands(notes) == ["right", "right"]
