"""Tests for apr_sim.media.audio: activations → notes → MIDI → fluidsynth WAV → muxed mp4."""

from __future__ import annotations

import subprocess

import imageio_ffmpeg
import mido
import numpy as np
import pytest
from apr_sim.media import audio
from apr_sim.media.audio import AudioError, NoteEvent


def _presses(t: int = 40) -> np.ndarray:
    act = np.zeros((t, 88), dtype=bool)
    act[5:15, 39] = True  # C4 (MIDI 60), 0.25 s .. 0.75 s
    act[20:25, 39] = True  # C4 again, 1.0 s .. 1.25 s
    act[30:, 87] = True  # C8 held to the end: 1.5 s .. 2.0 s
    return act


def test_activations_to_notes_known_values():
    notes = audio.activations_to_notes(_presses(), 0.05)
    assert [(n.key, round(n.start, 6), round(n.end, 6)) for n in notes] == [
        (39, 0.25, 0.75),
        (39, 1.0, 1.25),
        (87, 1.5, 2.0),
    ]


def test_activation_at_step_zero_starts_at_zero_and_no_presses_gives_no_notes():
    act = np.zeros((10, 88), dtype=bool)
    assert audio.activations_to_notes(act, 0.05) == []
    act[0:3, 0] = True
    assert audio.activations_to_notes(act, 0.05) == [NoteEvent(0, 0.0, 0.15000000000000002)]


def test_bad_activation_shapes_raise():
    with pytest.raises(ValueError, match="88"):
        audio.activations_to_notes(np.zeros((5, 89), bool), 0.05)
    with pytest.raises(ValueError, match="dt"):
        audio.activations_to_notes(np.zeros((5, 88), bool), 0.0)


def test_sustain_intervals():
    s = np.array([0, 1, 1, 0, 0, 1], dtype=bool)
    assert audio.sustain_intervals(s, 0.5) == [(0.5, 1.5), (2.5, 3.0)]


def test_midi_round_trip_timing(tmp_path):
    notes = audio.activations_to_notes(_presses(), 0.05)
    path = audio.write_midi(notes, tmp_path / "p.mid", sustain=[(0.5, 1.0)])
    t = 0.0
    ons, offs, pedal = [], [], []
    for msg in mido.MidiFile(str(path)):  # iterating a MidiFile yields delta times in seconds
        t += msg.time
        if msg.type == "note_on" and msg.velocity > 0:
            ons.append((msg.note, round(t, 3)))
        elif msg.type == "note_off":
            offs.append((msg.note, round(t, 3)))
        elif msg.type == "control_change" and msg.control == 64:
            pedal.append((msg.value, round(t, 3)))
    assert ons == [(60, 0.25), (60, 1.0), (108, 1.5)]
    assert sorted(offs) == [(60, 0.75), (60, 1.25), (108, 2.0)]
    assert pedal == [(127, 0.5), (0, 1.0)]


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else 0.0


def test_wav_is_loud_while_keys_sound_and_silent_before(tmp_path):
    wav = audio.synthesize_activations(_presses(), 0.05, tmp_path / "p.wav")
    samples, rate = audio.read_wav(wav)
    assert rate == audio.SAMPLE_RATE and samples.shape[1] == 2
    assert samples.shape[0] >= 2.0 * rate  # the whole performance (plus the release tail)
    before = samples[: int(0.2 * rate)]  # nothing pressed during the first 0.25 s
    during = samples[int(0.3 * rate) : int(0.7 * rate)]
    # tol[any-x86]: signal bound: silence is ~0 in int16 PCM, 1e-4 ≪ a sounding note's RMS
    assert _rms(before) < 1e-4
    assert _rms(during) > 30 * max(_rms(before), 1e-5)


def test_silent_performance_gives_silent_wav(tmp_path):
    wav = audio.synthesize_activations(np.zeros((20, 88), bool), 0.05, tmp_path / "s.wav")
    samples, _ = audio.read_wav(wav)
    assert _rms(samples) < 1e-4  # tol[any-x86]: signal bound: silence is ~0 in int16 PCM


def test_missing_soundfont_and_fluidsynth_raise_clear_errors(tmp_path, monkeypatch):
    with pytest.raises(AudioError, match="fluid-soundfont-gm"):
        audio.find_soundfont(tmp_path / "nope.sf2")
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(AudioError, match="apt-get install fluidsynth"):
        audio.synthesize_activations(_presses(), 0.05, tmp_path / "p.wav")


def test_add_audio_to_video_adds_an_audio_stream(tmp_path):
    video = tmp_path / "v.mp4"
    gen = imageio_ffmpeg.write_frames(str(video), (64, 48), fps=20, codec="libx264", macro_block_size=2)
    gen.send(None)
    for i in range(40):
        gen.send(np.full((48, 64, 3), 6 * i, np.uint8))
    gen.close()
    audio.add_audio_to_video(video, _presses(), 0.05)
    info = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-i", str(video)], capture_output=True, text=True)
    assert "Audio: aac" in info.stderr and "Video: h264" in info.stderr
    frames, secs = imageio_ffmpeg.count_frames_and_secs(str(video))
    # tol[any-x86]: container duration, ±0.1 s of 2 s (encoder padding), no float round-off
    assert frames == 40 and secs == pytest.approx(2.0, abs=0.1)
