"""Piano sound from simulated key presses: activations → MIDI (mido) → WAV (fluidsynth) → mp4 (ffmpeg)."""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import wave
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
from apr_hand.constants import NUM_KEYS

from apr_sim.world.piano_geometry import LOWEST_MIDI

DEFAULT_SOUNDFONTS: Final[tuple[str, ...]] = (
    "/usr/share/sounds/sf2/FluidR3_GM.sf2",
    "/usr/share/sounds/sf2/default-GM.sf2",
    "/usr/share/soundfonts/default.sf2",
)
SAMPLE_RATE: Final[int] = 44100
_TICKS_PER_BEAT: Final[int] = 480
_TEMPO_US: Final[int] = 500_000  # 120 bpm: 1 beat = 0.5 s, so 1 s = 960 ticks


class AudioError(RuntimeError):
    """Sound synthesis is unavailable or failed (the message names the missing piece and the fix)."""


@dataclass(frozen=True)
class NoteEvent:
    """One sounded note: key 0..87 pressed from ``start`` to ``end`` seconds."""

    key: int
    start: float
    end: float
    velocity: int = 80


def activations_to_notes(activations: np.ndarray, dt: float, velocity: int = 80) -> list[NoteEvent]:
    """Notes from per-step key activations (T, 88) bool sampled every ``dt`` s.

    A note starts at the step a key turns active and ends at the step it turns inactive (or at
    the end of the recording); a key active at step 0 starts at t = 0. Sorted by start, then key.
    """
    act = np.asarray(activations, dtype=bool)
    if act.ndim != 2 or act.shape[1] != NUM_KEYS:
        raise ValueError(f"activations must be (T, {NUM_KEYS}), got {act.shape}")
    if dt <= 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    t_steps = act.shape[0]
    padded = np.zeros((t_steps + 2, NUM_KEYS), dtype=np.int8)
    padded[1:-1] = act
    edges = np.diff(padded, axis=0)  # +1 at onsets (row t = step t), -1 at releases
    notes = []
    for key in range(NUM_KEYS):
        onsets = np.flatnonzero(edges[:, key] == 1)
        offsets = np.flatnonzero(edges[:, key] == -1)
        for on, off in zip(onsets, offsets, strict=True):
            notes.append(NoteEvent(key, on * dt, off * dt, velocity))
    notes.sort(key=lambda n: (n.start, n.key))
    return notes


def sustain_intervals(sustain: np.ndarray, dt: float) -> list[tuple[float, float]]:
    """(start, end) seconds of the pedal being down, from per-step activations (T,) bool."""
    s = np.asarray(sustain, dtype=bool).reshape(-1)
    padded = np.zeros(s.size + 2, dtype=np.int8)
    padded[1:-1] = s
    edges = np.diff(padded)
    return [
        (a * dt, b * dt) for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True)
    ]


def write_midi(
    notes: list[NoteEvent],
    path: str | Path,
    sustain: list[tuple[float, float]] | None = None,
    program: int = 0,
) -> Path:
    """A one-track MIDI file of ``notes`` (General MIDI ``program``, 0 = acoustic grand) and pedal."""
    import mido

    def ticks(seconds: float) -> int:
        return round(mido.second2tick(seconds, _TICKS_PER_BEAT, _TEMPO_US))

    events: list[tuple[int, int, mido.Message]] = []  # (tick, order, msg); note-offs before note-ons
    for n in notes:
        pitch = LOWEST_MIDI + int(n.key)
        if not 0 <= n.key < NUM_KEYS:
            raise ValueError(f"note key must be in 0..{NUM_KEYS - 1}, got {n.key}")
        events.append((ticks(n.start), 1, mido.Message("note_on", note=pitch, velocity=int(n.velocity))))
        events.append(
            (ticks(max(n.end, n.start + 1e-3)), 0, mido.Message("note_off", note=pitch, velocity=0))
        )
    for start, end in sustain or []:
        events.append((ticks(start), 1, mido.Message("control_change", control=64, value=127)))
        events.append((ticks(end), 0, mido.Message("control_change", control=64, value=0)))
    events.sort(key=lambda e: (e[0], e[1]))

    track = mido.MidiTrack()
    track.append(mido.MetaMessage("set_tempo", tempo=_TEMPO_US, time=0))
    track.append(mido.Message("program_change", program=program, time=0))
    now = 0
    for tick, _order, msg in events:
        track.append(msg.copy(time=tick - now))
        now = tick
    track.append(mido.MetaMessage("end_of_track", time=_TICKS_PER_BEAT))  # let the last note ring
    midi = mido.MidiFile(ticks_per_beat=_TICKS_PER_BEAT)
    midi.tracks.append(track)
    path = Path(path)
    midi.save(str(path))
    return path


def find_soundfont(soundfont: str | Path | None = None) -> Path:
    """The soundfont to use: the argument, ``$APR_SOUNDFONT``, or Debian's General-MIDI ones."""
    candidates = [soundfont] if soundfont else [os.environ.get("APR_SOUNDFONT"), *DEFAULT_SOUNDFONTS]
    for c in candidates:
        if c and Path(c).is_file():
            return Path(c)
    raise AudioError(
        f"no General-MIDI soundfont found (looked at {[str(c) for c in candidates if c]}): "
        "`apt-get install fluid-soundfont-gm` or set APR_SOUNDFONT=/path/to/font.sf2"
    )


def find_fluidsynth() -> str:
    """Path of the fluidsynth executable."""
    exe = shutil.which("fluidsynth")
    if exe is None:
        raise AudioError("fluidsynth is not installed: `apt-get install fluidsynth fluid-soundfont-gm`")
    return exe


def render_midi_to_wav(
    midi_path: str | Path,
    wav_path: str | Path,
    soundfont: str | Path | None = None,
    sample_rate: int = SAMPLE_RATE,
) -> Path:
    """Synthesise a MIDI file to a 16-bit stereo WAV with the fluidsynth CLI (fast render, no device)."""
    exe = find_fluidsynth()
    font = find_soundfont(soundfont)
    wav_path = Path(wav_path)
    cmd = [exe, "-ni", "-q", "-g", "0.8", "-r", str(sample_rate), "-T", "wav", "-F", str(wav_path)]
    res = subprocess.run([*cmd, str(font), str(midi_path)], capture_output=True, text=True, timeout=300)
    if res.returncode != 0 or not wav_path.is_file() or wav_path.stat().st_size <= 44:
        raise AudioError(
            f"fluidsynth failed (rc {res.returncode}): {res.stderr.strip() or res.stdout.strip()}"
        )
    return wav_path


def read_wav(path: str | Path) -> tuple[np.ndarray, int]:
    """(samples float32 in [-1, 1], shape (N, channels); sample rate) of a 16-bit PCM WAV."""
    with wave.open(str(path), "rb") as w:
        if w.getsampwidth() != 2:
            raise AudioError(f"{path}: expected 16-bit PCM, got {8 * w.getsampwidth()}-bit")
        raw = w.readframes(w.getnframes())
        samples = np.frombuffer(raw, dtype="<i2").reshape(-1, w.getnchannels()).astype(np.float32) / 32768.0
        return samples, w.getframerate()


def synthesize_activations(
    activations: np.ndarray,
    dt: float,
    wav_path: str | Path,
    sustain: np.ndarray | None = None,
    soundfont: str | Path | None = None,
) -> Path:
    """Key activations (T, 88) every ``dt`` s (+ optional pedal (T,)) → piano WAV at ``wav_path``."""
    notes = activations_to_notes(activations, dt)
    pedal = sustain_intervals(sustain, dt) if sustain is not None else None
    with tempfile.TemporaryDirectory(prefix="apr_audio_") as tmp:
        midi = write_midi(notes, Path(tmp) / "performance.mid", pedal)
        return render_midi_to_wav(midi, wav_path, soundfont)


def mux_audio(video_path: str | Path, wav_path: str | Path, out_path: str | Path) -> Path:
    """Copy the video stream and add the WAV as AAC; the result is as long as the video."""
    import imageio_ffmpeg

    ffmpeg = imageio_ffmpeg.get_ffmpeg_exe()
    cmd = [ffmpeg, "-y", "-loglevel", "error", "-i", str(video_path), "-i", str(wav_path)]
    cmd += ["-map", "0:v:0", "-map", "1:a:0", "-c:v", "copy", "-c:a", "aac", "-b:a", "160k"]
    cmd += ["-t", f"{_video_seconds(video_path):.3f}", str(out_path)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    if res.returncode != 0:
        raise AudioError(f"ffmpeg could not mux {wav_path} into {video_path}: {res.stderr.strip()}")
    return Path(out_path)


def _video_seconds(path: str | Path) -> float:
    import imageio_ffmpeg

    return float(imageio_ffmpeg.count_frames_and_secs(str(path))[1])


def add_audio_to_video(
    video_path: str | Path,
    activations: np.ndarray,
    dt: float,
    sustain: np.ndarray | None = None,
    soundfont: str | Path | None = None,
) -> Path:
    """Replace ``video_path`` by the same video with the synthesised sound of ``activations``.

    Raises ``AudioError`` (video left untouched) when fluidsynth, the soundfont or ffmpeg fail.
    """
    video_path = Path(video_path)
    with tempfile.TemporaryDirectory(prefix="apr_audio_") as tmp:
        wav = synthesize_activations(activations, dt, Path(tmp) / "performance.wav", sustain, soundfont)
        muxed = mux_audio(video_path, wav, Path(tmp) / ("muxed" + video_path.suffix))
        shutil.move(str(muxed), str(video_path))
    return video_path
