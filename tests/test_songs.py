"""Tests of apr_sim.world.songs: every loader on real files, hand assignment, goal rolls, errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import mido
import numpy as np
import pytest
from apr_hand.assets import rousseau_midi_dir
from apr_sim.world.piano_geometry import midi_to_key
from apr_sim.world.songs import (
    BUILTIN_SONGS,
    SONGS_DIR_ENV,
    Note,
    Song,
    SongFormatError,
    UnknownSongError,
    goal_roll,
    goal_window,
    list_songs,
    load_song,
    num_steps,
    song_from_midi,
    write_midi,
)


# ---------------------------------------------------------------- built-ins
def test_builtin_pieces() -> None:
    assert {"c_major_scale", "ode_to_joy", "twinkle_two_hands"} <= set(list_songs())
    for name in BUILTIN_SONGS:
        song = load_song(name)
        assert song.name == name and song.source == "builtin"
        assert 8.0 <= song.duration <= 20.0
        starts = [n.start for n in song.notes]
        assert starts == sorted(starts) and starts[0] == 0.0
    assert load_song("ode_to_joy").hands() == {"right"}
    assert load_song("ode_to_joy").notes[0].key == midi_to_key(64)  # E4
    scale = load_song("c_major_scale")
    assert [n.key + 21 for n in scale.notes[:8]] == [60, 62, 64, 65, 67, 69, 71, 72]
    duet = load_song("twinkle_two_hands")
    assert duet.hands() == {"left", "right"}
    assert max(n.key for n in duet.notes if n.hand == "left") < min(
        n.key for n in duet.notes if n.hand == "right"
    )


# ---------------------------------------------------------------- goal roll
def test_goal_roll_known_values() -> None:
    song = Song(
        "t",
        [Note(10, 0.0, 0.1), Note(10, 0.1, 0.2), Note(20, 0.149, 0.151), Note(30, 0.2, 0.5)],
        sustain=[(0.1, 0.3)],
    )
    roll = goal_roll(song, control_dt=0.05)
    assert roll.shape == (num_steps(song), 89) == (10, 89) and roll.dtype == np.float32
    # Key 10 struck twice back to back: released for one step in between.
    assert roll[:, 10].tolist() == [1, 0, 1, 1, 0, 0, 0, 0, 0, 0]
    assert roll[:, 20].tolist() == [0, 0, 0, 1, 0, 0, 0, 0, 0, 0]  # short note: one step
    assert roll[:, 30].tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 1, 1]
    assert roll[:, 88].tolist() == [0, 0, 1, 1, 1, 1, 0, 0, 0, 0]
    assert roll.sum() == 3 + 1 + 6 + 4


def test_goal_window_pads_past_the_end() -> None:
    roll = goal_roll(load_song("ode_to_joy"))
    T = roll.shape[0]
    w = goal_window(roll, 0)
    assert w.shape == (11, 89) and w.size == 979
    np.testing.assert_array_equal(w, roll[:11])
    tail = goal_window(roll, T - 3)
    np.testing.assert_array_equal(tail[:3], roll[-3:])
    assert not tail[3:].any()


# ---------------------------------------------------------------- MIDI
def test_midi_round_trip_keeps_notes_hands_and_pedal(tmp_path) -> None:
    song = load_song("twinkle_two_hands")
    song = Song(song.name, song.notes, sustain=[(1.0, 2.5), (4.0, 6.0)])
    back = song_from_midi(write_midi(song, tmp_path / "duet.mid", bpm=90))
    assert len(back.notes) == len(song.notes)
    for a, b in zip(song.notes, back.notes, strict=True):
        assert (a.key, a.hand, a.velocity) == (b.key, b.hand, b.velocity)
        # tol[any-x86]: MIDI tick quantisation at 90 bpm (~1 ms), not round-off
        assert abs(a.start - b.start) < 2e-3 and abs(a.end - b.end) < 2e-3
    # tol[any-x86]: MIDI tick quantisation at 90 bpm (~1 ms), not round-off
    np.testing.assert_allclose(back.sustain, song.sustain, atol=2e-3)


def test_midi_tempo_change_and_pitch_split(tmp_path) -> None:
    """One track, a tempo change mid-song: times follow the tempo map; hands split at middle C."""
    midi = mido.MidiFile(type=0, ticks_per_beat=100)
    tr = mido.MidiTrack()
    tr.append(mido.MetaMessage("set_tempo", tempo=500_000, time=0))  # 0.5 s a beat
    tr.append(mido.Message("note_on", note=48, velocity=70, time=0))
    tr.append(mido.Message("note_off", note=48, time=100))  # t = 0.5
    tr.append(mido.MetaMessage("set_tempo", tempo=1_000_000, time=0))  # 1 s a beat from here
    tr.append(mido.Message("note_on", note=72, velocity=90, time=100))  # t = 1.5
    tr.append(mido.Message("note_on", note=72, velocity=0, time=50))  # t = 2.0 (note_on vel 0 = off)
    tr.append(mido.Message("note_on", note=10, velocity=90, time=0))  # off the piano: dropped
    tr.append(mido.Message("note_off", note=10, time=10))
    midi.tracks.append(tr)
    midi.save(tmp_path / "one.mid")
    with pytest.warns(UserWarning, match="outside the 88-key range"):
        song = song_from_midi(tmp_path / "one.mid")
    assert [(n.key + 21, n.hand) for n in song.notes] == [(48, "left"), (72, "right")]
    # tol[any-x86]: tick times of an exact tempo map: exact in float64 to ~1 ulp
    np.testing.assert_allclose([(n.start, n.end) for n in song.notes], [(0, 0.5), (1.5, 2.0)])


@pytest.mark.skipif(rousseau_midi_dir() is None, reason="robopianist wheel (Rousseau MIDIs) not installed")
def test_rousseau_midis() -> None:
    noct = load_song("rousseau_nocturne")
    midi = mido.MidiFile(Path(noct.source))
    names = {t.name: sum(m.type == "note_on" and m.velocity > 0 for m in t) for t in midi.tracks}
    assert sum(n.hand == "left" for n in noct.notes) == names["Left Hand"]  # track → hand
    assert sum(n.hand == "right" for n in noct.notes) == names["Right Hand"]
    assert noct.sustain and noct.notes[0].start == 0.0
    twinkle = load_song("rousseau_twinkle")
    assert len(twinkle.notes) == 34 and twinkle.sustain
    assert all((n.hand == "left") == (n.key + 21 < 60) for n in twinkle.notes)  # one track: pitch split
    for s in (noct, twinkle):
        roll = goal_roll(s)
        assert roll.shape[0] == num_steps(s) and roll[:, :88].any(axis=1).mean() > 0.5


# ---------------------------------------------------------------- PianoMime
def test_stan_by_prefix_and_demonstration(pianomime_dir) -> None:
    song = load_song("stan", songs_dir=pianomime_dir)
    assert song.name == "Stan_1" and len(song.notes) == 138
    assert load_song("STAN_1").name == "Stan_1"  # default search finds ../shared/data/pianomime
    assert load_song(pianomime_dir / "Stan_1").name == "Stan_1"  # a folder path
    demo = song.demonstration
    assert demo is not None and demo.fingertips.shape == (537, 2, 5, 3)
    assert demo.wrists.shape == (537, 2, 3) and demo.fingering.shape == (537, 2, 5)
    raw = np.load(pianomime_dir / "Stan_1" / "Stan_1_right_hand_action_list.npy")
    np.testing.assert_array_equal(demo.fingertips[:, 1, 2], raw[:, 0:3, 3])  # right middle finger
    np.testing.assert_array_equal(demo.wrists[:, 1], raw[:, 0:3, 0])
    np.testing.assert_array_equal(demo.fingering[:, 1], raw[:, 7, 1:].astype(int))
    # Track-based hand assignment agrees with the human's hands.
    for h, side in enumerate(("left", "right")):
        keys = {n.key for n in song.notes if n.hand == side}
        assert keys <= set(demo.fingering[:, h].ravel().tolist())
    # The demonstration is aligned with the (silence-trimmed) notes at 20 Hz.
    roll = goal_roll(song)
    assert roll.shape == (537, 89) and song.notes[0].start == 0.0
    t, h, f = np.nonzero(demo.fingering >= 0)
    assert roll[t, demo.fingering[t, h, f]].mean() > 0.7
    assert song.sustain and roll[:, 88].any()


def _copy_pianomime(src: Path, dst_dir: Path, name: str) -> Path:
    d = dst_dir / name
    d.mkdir(parents=True)
    shutil.copy(src / "Stan_1.mid", d / f"{name}.mid")
    for s in ("left", "right"):
        shutil.copy(src / f"Stan_1_{s}_hand_action_list.npy", d / f"{name}_{s}_hand_action_list.npy")
    return d


def test_songs_dir_env_and_listing(pianomime_dir, tmp_path, monkeypatch) -> None:
    _copy_pianomime(pianomime_dir / "Stan_1", tmp_path, "Etude_9")
    write_midi(load_song("ode_to_joy"), tmp_path / "my_tune.mid")
    monkeypatch.setenv(SONGS_DIR_ENV, str(tmp_path))
    names = list_songs()
    assert {"Etude_9", "my_tune", "Stan_1"} <= set(names)
    assert load_song("etude").demonstration is not None
    assert load_song("my_tune").hands() == {"right"}


@pytest.mark.parametrize(
    "damage, match",
    [
        (lambda a: a[:, :, :5], r"shape \(537, 8, 5\)"),
        (lambda a: a[:, :7], r"shape \(537, 7, 6\)"),
        (lambda a: a[:100], "differ in length"),
        (lambda a: np.where(np.arange(6) == 2, np.nan, a), "non-finite"),
        (lambda a: np.where((np.arange(8) == 7)[:, None], 99.0, a), "key indices"),
    ],
)
def test_bad_pianomime_arrays(pianomime_dir, tmp_path, damage, match) -> None:
    d = _copy_pianomime(pianomime_dir / "Stan_1", tmp_path, "Broken")
    p = d / "Broken_left_hand_action_list.npy"
    np.save(p, damage(np.load(p)))
    with pytest.raises(SongFormatError, match=match):
        load_song(d)


def test_pianomime_missing_one_hand(pianomime_dir, tmp_path) -> None:
    d = _copy_pianomime(pianomime_dir / "Stan_1", tmp_path, "Half")
    (d / "Half_right_hand_action_list.npy").unlink()
    with pytest.raises(SongFormatError, match="incomplete"):
        load_song("half", songs_dir=tmp_path)


# ---------------------------------------------------------------- errors
def test_corrupt_and_empty_midi(tmp_path) -> None:
    bad = tmp_path / "bad.mid"
    bad.write_bytes(b"MThd\x00\x00\x00\x06garbage" + bytes(range(40)))
    with pytest.raises(SongFormatError, match="not a readable MIDI file"):
        load_song(bad)
    (tmp_path / "text.mid").write_text("hello")
    with pytest.raises(SongFormatError, match="not a readable MIDI file"):
        load_song(tmp_path / "text.mid")
    empty = mido.MidiFile()
    empty.tracks.append(mido.MidiTrack([mido.MetaMessage("set_tempo", tempo=500_000)]))
    empty.save(tmp_path / "empty.mid")
    with pytest.raises(SongFormatError, match="no playable notes"):
        load_song(tmp_path / "empty.mid")
    with pytest.raises(SongFormatError, match="does not exist"):
        load_song(tmp_path / "nope.mid")


def test_unknown_and_ambiguous_names(tmp_path) -> None:
    with pytest.raises(UnknownSongError) as err:
        load_song("no_such_song", songs_dir=tmp_path)
    msg = str(err.value)
    assert "no_such_song" in msg and "ode_to_joy" in msg and str(tmp_path) in msg
    write_midi(load_song("ode_to_joy"), tmp_path / "ode_a.mid")
    with pytest.raises(UnknownSongError, match="ambiguous"):
        load_song("ode", songs_dir=tmp_path)  # ode_a, ode_to_joy
    assert issubclass(UnknownSongError, LookupError)


def test_note_validation() -> None:
    with pytest.raises(SongFormatError):
        Note(88, 0.0, 1.0)
    with pytest.raises(SongFormatError):
        Note(3, 1.0, 0.5)
