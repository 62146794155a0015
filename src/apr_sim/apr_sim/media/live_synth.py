"""Live piano sound: a fluidsynth child process fed note events through its command shell on stdin.

``choose_audio(mode)`` decides how the mirror sounds: ``live`` (fluidsynth to the audio device),
``wav`` (a WAV rendered from the MIDI file at the end), or ``off``. ``auto`` is ``live`` when an
audio device is found (``audio_device``: a PulseAudio/PipeWire socket or an ALSA PCM device) and
``wav`` otherwise. ``LiveSynth`` starts ``fluidsynth -a DRIVER FONT`` and writes ``noteon``/``noteoff``
shell commands; a driver that cannot open its device makes fluidsynth exit, which ``LiveSynth``
reports as ``AudioError`` with fluidsynth's reason. Start-up is a handshake, not a wait: ``LiveSynth``
asks the shell a question and takes the answer (up) or the exit (failed), however long the sound font
takes to load. The ``file`` driver writes the live sound to
``audio.file.name`` in real time (no device needed: what the tests use).
"""

from __future__ import annotations

import os
import queue
import subprocess
import threading
import time
from pathlib import Path
from typing import Final

from apr_sim.media.audio import AudioError, find_fluidsynth, find_soundfont

AUDIO_MODES: Final[tuple[str, ...]] = ("auto", "live", "wav", "off")
START_TIMEOUT_S: Final[float] = 60.0  # loading a 140 MB sound font on a busy machine: a hang bound
READY_QUERY: Final[str] = "get synth.gain"  # fluidsynth's shell answers it once the synth and driver are up


def audio_device(env: dict[str, str] | None = None, dev_snd: Path = Path("/dev/snd")) -> str | None:
    """The fluidsynth audio driver for the audio device found here, or None when there is none."""
    env = dict(os.environ if env is None else env)
    runtime = env.get("XDG_RUNTIME_DIR", "")
    if env.get("PULSE_SERVER") or (runtime and Path(runtime, "pulse", "native").exists()):
        return "pulseaudio"
    if runtime and Path(runtime, "pipewire-0").exists():
        return "pipewire"
    if dev_snd.is_dir() and any(p.name.startswith("pcm") for p in dev_snd.iterdir()):
        return "alsa"
    return None


def choose_audio(
    mode: str, driver: str = "", env: dict[str, str] | None = None, dev_snd: Path = Path("/dev/snd")
) -> tuple[str, str, str]:
    """(mode, driver, why) for the requested ``mode`` (one of ``AUDIO_MODES``); ``driver`` forces one."""
    if mode not in AUDIO_MODES:
        raise ValueError(f"audio must be one of {AUDIO_MODES}, got {mode!r}")
    if mode in ("wav", "off"):
        return mode, "", f"audio:={mode}"
    found = driver or audio_device(env, dev_snd)
    if found:
        return "live", found, f"audio driver {found}" + (" (given)" if driver else " (found)")
    if mode == "live":
        return (
            "wav",
            "",
            (
                "audio:=live but no audio device found (no PulseAudio/PipeWire socket, no /dev/snd PCM): "
                "writing a WAV at the end instead; give audio_driver:=alsa|pulseaudio|... to force one"
            ),
        )
    return "wav", "", "no audio device found: the sound goes to a WAV file at the end"


class LiveSynth:
    """One fluidsynth process playing notes as they come (General MIDI channel 0, piano)."""

    def __init__(
        self,
        driver: str,
        soundfont: str | Path | None = None,
        gain: float = 0.8,
        options: dict[str, str] | None = None,
    ) -> None:
        exe, font = find_fluidsynth(), find_soundfont(soundfont)
        cmd = [exe, "-q", "-a", driver, "-g", str(gain), "-o", "shell.prompt="]
        for k, v in (options or {}).items():
            cmd += ["-o", f"{k}={v}"]
        self.driver = driver
        self.proc = subprocess.Popen(
            [*cmd, str(font)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,  # Ctrl-C in the terminal reaches the mirror only; it stops us
        )
        # The shell's output (prompts, answers) is read by a thread of its own, so a full pipe can
        # never block fluidsynth; the first answer says it is up, EOF says it exited.
        self._answers: queue.Queue[str | None] = queue.Queue()
        self._starting = True  # after the handshake the reader discards the shell's output
        threading.Thread(target=self._read_stdout, daemon=True).start()
        try:
            self._send(READY_QUERY)
            up = self._await_answer(START_TIMEOUT_S)
        except AudioError:
            up = False
        self._starting = False
        if not up:
            if self.proc.poll() is None:  # no answer in time: a hang, not a driver error
                self.close()
                raise AudioError(f"fluidsynth -a {driver} did not answer within {START_TIMEOUT_S:.0f} s")
            err = (self.proc.stderr.read() or "").strip().splitlines()
            reason = next((ln for ln in reversed(err) if "audio" in ln.lower()), err[-1] if err else "")
            raise AudioError(f"fluidsynth -a {driver} exited at start ({reason or 'no reason given'})")

    def _read_stdout(self) -> None:
        for line in self.proc.stdout:
            if self._starting:
                self._answers.put(line)
        self._answers.put(None)  # EOF: fluidsynth exited

    def _await_answer(self, timeout: float) -> bool:
        """Whether the shell answered READY_QUERY (a number) before it exited or ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self._answers.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                return False
            if line is None:
                self.proc.wait()
                return False
            try:
                float(line.strip().lstrip(">").strip())
                return True
            except ValueError:
                continue  # the banner, a prompt

    def _send(self, line: str) -> None:
        if self.proc.poll() is not None:
            raise AudioError(f"fluidsynth exited (rc {self.proc.returncode})")
        try:
            self.proc.stdin.write(line + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError) as exc:
            raise AudioError(f"fluidsynth stopped reading commands: {exc}") from None

    def note_on(self, pitch: int, velocity: int) -> None:
        """Start MIDI note ``pitch`` at ``velocity`` (1..127)."""
        self._send(f"noteon 0 {int(pitch)} {max(1, min(127, int(velocity)))}")

    def note_off(self, pitch: int) -> None:
        """Release MIDI note ``pitch``."""
        self._send(f"noteoff 0 {int(pitch)}")

    def close(self, timeout: float = 5.0) -> int | None:
        """Quit fluidsynth (its ``quit`` command, then SIGTERM/SIGKILL of the process we started)."""
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write("quit\n")
                self.proc.stdin.close()
            except (BrokenPipeError, OSError):
                pass
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.terminate()
                try:
                    self.proc.wait(timeout=timeout)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
        if self.proc.stderr is not None:
            self.proc.stderr.close()
        return self.proc.returncode
