"""The sound of a live performance (the mirror's): note events → a MIDI file kept valid on disk, live
fluidsynth when there is an audio device, a WAV at the end otherwise (``apr_sim.media.live_synth``,
``apr_sim.media.note_events``, ``apr_sim.media.audio``)."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

from apr_sim.media.audio import AudioError, render_midi_to_wav
from apr_sim.media.live_synth import LiveSynth, choose_audio
from apr_sim.media.note_events import Performance, midi_pitch, save_midi


class MidiSaver:
    """Writes the newest snapshot of a performance's notes to ``path`` on its own thread: a save
    (two fsyncs, 7-50 ms here, more on a busy disk) must not stall the mirror's control tick. Only
    the newest snapshot is kept; ``close`` waits for the write in progress."""

    def __init__(self, path: Path, log: Any) -> None:
        self.path, self.log = path, log
        self.saves = 0
        self._pending: list | None = None
        self._closed = False
        self._wake = threading.Condition()
        self._thread = threading.Thread(target=self._run, name="midi-saver", daemon=True)
        self._thread.start()

    def save(self, notes: list) -> None:
        with self._wake:
            self._pending = notes
            self._wake.notify()

    def _run(self) -> None:
        while True:
            with self._wake:
                while self._pending is None and not self._closed:
                    self._wake.wait()
                notes, self._pending = self._pending, None
                if notes is None:  # closed, nothing left to write
                    return
            try:
                save_midi(notes, self.path)
                self.saves += 1
            except OSError as exc:  # the disk: say so, keep playing; the next save tries again
                self.log.error(f"could not rewrite {self.path}: {exc}")

    def close(self) -> None:
        """Write what is pending, then stop the thread."""
        with self._wake:
            self._closed = True
            self._wake.notify()
        self._thread.join()


class PerformanceSound:
    """Where a live performance's notes go: the MIDI file ``<stem>.mid`` always, plus a live
    fluidsynth or ``<stem>.wav`` at the end (``audio`` / ``driver`` as ``choose_audio``).
    ``log`` takes ``info``/``error`` calls (a ROS logger)."""

    def __init__(
        self, stem: Path, audio: str, driver: str, soundfont: str | None, velocity: int, log: Any
    ) -> None:
        self.log = log
        self.midi_path, self.wav_path = stem.with_suffix(".mid"), stem.with_suffix(".wav")
        self.performance = Performance(velocity=int(velocity))
        self.soundfont = soundfont or None
        self.mode, driver, why = choose_audio(audio, driver)
        self.synth: LiveSynth | None = None
        if self.mode == "live":
            options = {"audio.file.name": str(stem.with_suffix(".live.wav"))} if driver == "file" else {}
            try:
                self.synth = LiveSynth(driver, self.soundfont, options=options)
                log.info(f"sound: live through fluidsynth ({why})")
            except AudioError as exc:
                self.mode = "wav"
                log.error(
                    f"no live sound: {exc}. Writing {self.wav_path} at the end instead "
                    "(fix: check the audio device, or pick audio_driver:=..., or audio:=wav)"
                )
        if self.mode != "live":
            log.info(f"sound: {self.mode} ({why}); the performance goes to {self.midi_path}")
        self.dirty = True
        self.saved_at = time.monotonic()
        self.saver = MidiSaver(self.midi_path, log)

    def events(self, events: list[tuple[int, bool]], t: float) -> None:
        """Key events at performance time ``t`` (s): into the performance and the live synth."""
        for key, on in events:
            changed = self.performance.press(key, t) if on else self.performance.release(key, t)
            if not changed:
                continue
            self.dirty = True
            if self.synth is not None:
                try:
                    if on:
                        self.synth.note_on(midi_pitch(key), self.performance.velocity)
                    else:
                        self.synth.note_off(midi_pitch(key))
                except AudioError as exc:
                    self.log.error(f"live sound stopped: {exc}; writing {self.wav_path} at the end instead")
                    self.synth.close()
                    self.synth, self.mode = None, "wav"

    def flush(self, t: float, every_s: float) -> None:
        """Rewrite the MIDI file (on the saver's thread) if notes changed and ``every_s`` passed."""
        if self.dirty and time.monotonic() - self.saved_at >= every_s:
            self.saver.save(self.performance.notes(t))
            self.dirty, self.saved_at = False, time.monotonic()

    def close(self, t: float) -> dict:
        """Final MIDI (held notes end at ``t``), the WAV in wav mode, fluidsynth stopped."""
        if self.synth is not None:
            self.synth.close()
        self.saver.close()  # its last write done before the final one
        notes = self.performance.notes(t)
        save_midi(notes, self.midi_path)
        out = {"midi": str(self.midi_path), "notes": len(notes), "wav": None, "audio": self.mode}
        if self.mode == "wav" and notes:
            try:
                out["wav"] = str(render_midi_to_wav(self.midi_path, self.wav_path, self.soundfont))
            except AudioError as exc:
                self.log.error(f"no WAV written: {exc}")
        return out
