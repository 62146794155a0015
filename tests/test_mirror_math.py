"""The live mirror's pure functions: calibration mapping, actuator targets, hold gating, note events,
the atomic MIDI file and the audio choice (no ROS, no processes)."""

from __future__ import annotations

import mido
import numpy as np
import pytest
from apr_hand.spec import FOREARM_JOINTS, HAND_ACTUATORS, HAND_JOINTS, TENDON_ACTUATOR_JOINTS, prefixed
from apr_sim.media.live_synth import choose_audio
from apr_sim.media.note_events import Performance, key_edges, midi_pitch, save_midi
from apr_sim.serve.mirror_calibration import (
    BODY_TO_KEYBOARD,
    Calibration,
    CalibrationError,
    StillnessWindow,
    forearm_target,
    heading_from_wrists,
    keyboard_offset,
    rate_limit,
    rot_z,
)
from apr_sim.serve.mirror_control import HandGate, MirrorInputError, hand_controls, joint_vector
from apr_sim.world.env_model import env_model

RNG = np.random.default_rng(7)
J = {n: i for i, n in enumerate(HAND_JOINTS)}
LEFT, RIGHT = np.array([0.35, 0.17, 0.8]), np.array([0.36, -0.16, 0.81])  # facing +x, left hand at +y


# ------------------------------------------------------------------ calibration
def test_heading_is_zero_facing_the_frame_and_turns_with_the_player():
    # tol[any-x86]: float64 arctan2 of the same inputs; rel 1e-6 ≫ ulp
    assert heading_from_wrists(LEFT, RIGHT) == pytest.approx(np.arctan2(0.01, 0.33))
    for theta in RNG.uniform(-np.pi, np.pi, 20):
        r = rot_z(theta)
        got = heading_from_wrists(r @ [0, 0.2, 0.8], r @ [0, -0.2, 0.8])
        # tol[any-x86]: float64 rotation then arctan2: ~1e-16 ≪ 1e-12
        assert np.angle(np.exp(1j * (got - theta))) == pytest.approx(0.0, abs=1e-12)


def test_heading_needs_hands_apart():
    with pytest.raises(CalibrationError, match="apart"):
        heading_from_wrists(LEFT, LEFT + [0.03, 0.0, 0.0])


def test_keyboard_offset_axes_scale_and_rotation_invariance():
    # Facing the frame: forward (+x) reaches away from the player (sim -x), right (-y) goes up the
    # keyboard (sim +y, the higher keys), up stays up.
    # tol[any-x86] (block): θ = 0: cos 1, sin 0, products and sums exact; 1e-15 absorbs signed zeros
    np.testing.assert_allclose(keyboard_offset([0.1, 0, 0], 0.0, 1.0), [-0.1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(keyboard_offset([0, -0.1, 0], 0.0, 1.0), [0, 0.1, 0], atol=1e-15)
    np.testing.assert_allclose(keyboard_offset([0, 0, 0.1], 0.0, 2.0), [0, 0, 0.2], atol=1e-15)
    # A player turned by θ moving in their own body axes gives the same keyboard motion.
    for _ in range(20):
        theta, d = RNG.uniform(-np.pi, np.pi), RNG.normal(size=3)
        # tol[any-x86]: float64 3×3 products of O(1) values: ~1e-16 relative ≪ rtol 1e-7
        np.testing.assert_allclose(keyboard_offset(rot_z(theta) @ d, theta, 1.3), 1.3 * BODY_TO_KEYBOARD @ d)
    # Linear in the displacement.
    a, b = RNG.normal(size=3), RNG.normal(size=3)
    # tol[any-x86]: float64 3×3 products of O(1) values (seeded): ~1e-16 relative ≪ rtol 1e-7
    np.testing.assert_allclose(
        keyboard_offset(a + b, 0.4, 1.0), keyboard_offset(a, 0.4, 1.0) + keyboard_offset(b, 0.4, 1.0)
    )


def test_forearm_target_is_rest_at_the_calibration_pose_and_stays_in_range():
    cal = Calibration.from_wrists({"left": LEFT, "right": RIGHT})
    rest = np.array([0.06, 0.01, -0.035])
    # tol[any-x86]: at the calibration pose the offset is 0 exactly: rest comes back unchanged
    np.testing.assert_allclose(forearm_target(LEFT, "left", cal, rest, 1.0), rest)
    model = env_model()  # the ranges of the world the mirror drives
    lo, hi = model.jnt_range[[model.joint("rh_" + j).id for j in FOREARM_JOINTS]].T
    for _ in range(200):
        t = forearm_target(RIGHT + RNG.normal(scale=2.0, size=3), "right", cal, rest, 3.0)
        assert np.all(t >= lo) and np.all(t <= hi)
    # Each hand is relative to its own resting wrist.
    # tol[any-x86]: at the calibration pose the offset is 0 exactly: rest comes back unchanged
    np.testing.assert_allclose(forearm_target(RIGHT, "right", cal, rest, 1.0), rest)


def test_calibration_without_hands_heading_faces_the_frame():
    cal = Calibration.from_wrists({"left": LEFT, "right": LEFT + [0.0, 0.001, 0.0]}, use_hands_heading=False)
    assert cal.heading == 0.0
    with pytest.raises(CalibrationError, match="right"):
        Calibration.from_wrists({"left": LEFT})


def test_rate_limit_never_exceeds_the_step_and_reaches_the_target():
    prev = np.zeros(3)
    target = np.array([0.3, -0.4, 0.0])  # 0.5 m away
    steps = 0
    # tol[any-x86]: loop guard: the rate-limited steps land on the target to ~1e-16
    while not np.allclose(prev, target):
        nxt = rate_limit(prev, target, 0.005)
        assert np.linalg.norm(nxt - prev) <= 0.005 + 1e-12
        assert np.linalg.norm(target - nxt) < np.linalg.norm(target - prev)  # always closer
        prev, steps = nxt, steps + 1
        assert steps < 1000
    assert steps == 100  # 0.5 m at 5 mm per step
    # tol[any-x86]: already at the target: returned unchanged
    np.testing.assert_allclose(rate_limit(target, target, 0.001), target)


def test_stillness_window_needs_the_full_duration_and_stillness():
    w = StillnessWindow(0.5, 0.01)
    for i in range(15):  # 30 Hz for < 0.5 s
        w.add(i / 30, LEFT)
        assert w.resting() is None
    w.add(16 / 30, LEFT)
    # tol[any-x86]: the mean of equal float64 values: ≤ a few ulp ≪ rtol 1e-7
    np.testing.assert_allclose(w.resting(), LEFT)
    w.add(17 / 30, LEFT + [0.05, 0, 0])  # moved: not resting until the window has passed it
    assert w.resting() is None
    for i in range(18, 40):
        w.add(i / 30, LEFT + [0.05, 0, 0])
    # tol[any-x86]: the mean of equal float64 values: ≤ a few ulp ≪ rtol 1e-7
    np.testing.assert_allclose(w.resting(), LEFT + [0.05, 0, 0])
    w.clear()
    assert w.resting() is None


# ------------------------------------------------------------------ actuators and gating
def test_hand_controls_tendons_get_j1_plus_j2_and_the_rest_their_joint():
    q = RNG.normal(size=24)
    u = hand_controls(q)
    assert u.shape == (len(HAND_ACTUATORS),)
    for a, val in zip(HAND_ACTUATORS, u, strict=True):
        if a in TENDON_ACTUATOR_JOINTS:
            j1, j2 = TENDON_ACTUATOR_JOINTS[a]
            # tol[any-x86]: a float64 sum of two values; rel 1e-6 ≫ ulp
            assert val == pytest.approx(q[J[j1]] + q[J[j2]])
        else:
            assert val == pytest.approx(q[J[a.removeprefix("A_")]])  # tol[any-x86]: a copy: exact
    # J1 and J2 only matter through their sum; J1 of a long finger has no actuator of its own.
    q2 = q.copy()
    q2[J["FFJ1"]] += 0.2
    q2[J["FFJ2"]] -= 0.2
    # tol[any-x86]: (a + 0.2) + (b − 0.2) vs a + b of O(1) values (seeded): ~1e-16 ≪ rtol 1e-7
    np.testing.assert_allclose(hand_controls(q2), u)
    # Every joint drives exactly one actuator (the tendon joints share one).
    np.testing.assert_allclose(hand_controls(np.ones(24)).sum(), 24)  # tol[any-x86]: exact (a sum of ones)


def test_joint_vector_reorders_by_name_and_rejects_bad_frames():
    names = prefixed("right", HAND_JOINTS)
    q = RNG.normal(size=24)
    perm = RNG.permutation(24)
    # tol[any-x86]: a permutation: exact
    np.testing.assert_allclose(joint_vector("right", [names[i] for i in perm], q[perm].tolist()), q)
    with pytest.raises(MirrorInputError, match="lacks"):
        joint_vector("left", names, q.tolist())  # the other hand's names
    bad = q.copy()
    bad[3] = np.nan
    with pytest.raises(MirrorInputError, match="non-finite"):
        joint_vector("right", names, bad.tolist())
    with pytest.raises(MirrorInputError, match="positions"):
        joint_vector("right", names, q[:5].tolist())


def test_hand_gate_follows_only_fresh_tracked_calibrated_hands():
    g = HandGate(stale_s=0.25)
    assert g.update(0.0, True) == (False, None)  # nothing yet: held, no transition to report
    assert "no tracked skeleton" in g.problem(0.0, True)
    g.on_skeleton(0.0, True)
    assert "no retargeted joint state" in g.problem(0.0, True)
    g.on_joints(0.0)
    assert g.problem(0.1, False) == "not calibrated yet"
    assert g.update(0.1, True) == (True, "following")
    assert g.update(0.2, True) == (True, None)
    g.on_skeleton(0.3, False)  # the tracker lost the hand: held at once
    follow, change = g.update(0.3, True)
    assert not follow and change.startswith("lost: tracking lost")
    g.on_skeleton(0.4, True)
    g.on_joints(0.4)
    assert g.update(0.4, True) == (True, "following")
    # Joint states stop (the retargeter drops invalid frames): held once they are stale.
    g.on_skeleton(0.7, True)
    assert g.update(0.6, True)[0]
    follow, change = g.update(0.7, True)
    assert not follow and "joint states stale" in change


# ------------------------------------------------------------------ notes and MIDI
def test_key_edges_are_exactly_the_changes():
    for _ in range(50):
        a, b = RNG.random(88) < 0.2, RNG.random(88) < 0.2
        on, off = key_edges(a, b)
        c = a.copy()
        c[on], c[off] = True, False
        np.testing.assert_array_equal(c, b)  # applying the edges turns a into b
        assert not set(on) & set(off) and np.all(b[on]) and not np.any(b[off])
    with pytest.raises(ValueError):
        key_edges(np.zeros(87, bool), np.zeros(88, bool))


def test_performance_closes_held_notes_and_midi_is_written_atomically(tmp_path):
    perf = Performance(velocity=90)
    assert perf.press(39, 0.5) and not perf.press(39, 0.6)  # a held key does not restart
    assert perf.press(40, 1.0) and perf.release(40, 1.5) and not perf.release(40, 1.6)
    notes = perf.notes(until=2.0)  # key 39 still down (e.g. Ctrl-C mid-note): it ends at 2.0
    assert [(n.key, n.start, n.end) for n in notes] == [(39, 0.5, 2.0), (40, 1.0, 1.5)]
    path = save_midi(notes, tmp_path / "take.mid")
    midi = mido.MidiFile(str(path))
    ons = [m for m in midi if m.type == "note_on" and m.velocity > 0]
    assert [m.note for m in ons] == [midi_pitch(39), midi_pitch(40)] == [60, 61]
    # tol[any-x86]: MIDI tick quantisation; 0.01 s ≫ a tick
    assert midi.length == pytest.approx(2.0 + 0.5, abs=0.01)  # + the end-of-track tail
    # A failing write leaves the previous file whole and no temporary file behind.
    with pytest.raises(ValueError):
        save_midi([type(notes[0])(200, 0.0, 1.0)], path)
    assert len(mido.MidiFile(str(path)).tracks[0]) > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.mid"]


def test_choose_audio_degrades_to_wav_without_a_device(tmp_path):
    no_device, snd = {"XDG_RUNTIME_DIR": str(tmp_path)}, tmp_path / "snd"
    assert choose_audio("auto", env=no_device, dev_snd=snd)[:2] == ("wav", "")
    mode, _, why = choose_audio("live", env=no_device, dev_snd=snd)
    assert mode == "wav" and "no audio device found" in why
    (tmp_path / "pulse").mkdir()
    (tmp_path / "pulse" / "native").touch()
    assert choose_audio("auto", env=no_device)[:2] == ("live", "pulseaudio")
    assert choose_audio("live", driver="file", env={})[:2] == ("live", "file")
    assert choose_audio("off", env=no_device)[0] == "off"
    (tmp_path / "pulse" / "native").unlink()
    snd.mkdir()
    (snd / "pcmC0D0p").touch()
    assert choose_audio("auto", env=no_device, dev_snd=snd)[:2] == ("live", "alsa")
    with pytest.raises(ValueError, match="audio must be one of"):
        choose_audio("loud")
