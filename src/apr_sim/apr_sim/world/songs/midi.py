"""MIDI files → Songs (mido): per-track notes, tempo map, sustain (CC 64) and hand assignment.

A MIDI file is data from anywhere (docs/security.md): the reader bounds what one can cost (file
size, note count, song length: a goal roll is allocated per control step) and turns every defect
(bad bytes, zero tempo, SMPTE or zero time division) into a ``SongFormatError``.
"""

from __future__ import annotations

import bisect
import warnings
from pathlib import Path

import mido

from apr_sim.world.piano_geometry import HIGHEST_MIDI, LOWEST_MIDI
from apr_sim.world.songs.song import Hand, Note, Song, SongFormatError

SUSTAIN_CC = 64
SPLIT_PITCH = 60  # middle C: notes below go to the left hand when no track tells
_DRUM_CHANNEL = 9
MAX_MIDI_BYTES = 2**20  # piano pieces are < 200 kB; a full 1 MiB file of notes loads in ~2 s
MAX_NOTES = 100_000  # a long concerto has ~30 000
MAX_SONG_SECONDS = 3600.0  # the goal roll holds 20 rows of 89 per second
_SMPTE_BIT = 0x8000  # set in the header's division field: SMPTE frames, not ticks per beat


class _TempoMap:
    """Ticks → seconds over a file's merged tempo changes."""

    def __init__(self, midi: mido.MidiFile) -> None:
        changes: dict[int, int] = {}
        for track in midi.tracks:
            tick = 0
            for msg in track:
                tick += msg.time
                if msg.type == "set_tempo":
                    if msg.tempo <= 0:
                        raise SongFormatError(
                            f"set_tempo of {msg.tempo} µs per beat at tick {tick}: a tempo must be positive"
                        )
                    changes[tick] = msg.tempo
        ticks = sorted(changes)
        if not ticks or ticks[0] != 0:
            ticks.insert(0, 0)
            changes.setdefault(0, 500_000)  # MIDI default: 120 bpm
        self._ticks = ticks
        self._tempos = [changes[t] for t in ticks]
        self._tpb = midi.ticks_per_beat
        self._secs = [0.0]
        for i in range(1, len(ticks)):
            self._secs.append(self._secs[-1] + self._span(ticks[i] - ticks[i - 1], self._tempos[i - 1]))

    def _span(self, ticks: int, tempo: int) -> float:
        return ticks * tempo / (1e6 * self._tpb)

    def seconds(self, tick: int) -> float:
        i = bisect.bisect_right(self._ticks, tick) - 1
        return self._secs[i] + self._span(tick - self._ticks[i], self._tempos[i])


def _read(path: Path) -> mido.MidiFile:
    if not path.is_file():
        raise SongFormatError(f"MIDI file not found: {path}")
    if (size := path.stat().st_size) > MAX_MIDI_BYTES:
        raise SongFormatError(
            f"{path} has {size} bytes, more than the {MAX_MIDI_BYTES} a piano MIDI file needs: not a song"
        )
    try:
        midi = mido.MidiFile(str(path))
    except Exception as exc:  # mido raises OSError, EOFError, ValueError, KeyError… on bad data
        raise SongFormatError(
            f"{path} is not a readable MIDI file ({type(exc).__name__}: {exc}); re-export it as a "
            "standard MIDI file (.mid)"
        ) from exc
    if midi.type == 2:
        raise SongFormatError(f"{path}: MIDI type 2 (asynchronous tracks) is not supported")
    if not 0 < midi.ticks_per_beat < _SMPTE_BIT:
        raise SongFormatError(
            f"{path}: time division {midi.ticks_per_beat} is not a positive ticks-per-beat count "
            "(zero, or SMPTE frames, which are not supported): re-export it with a tempo-based division"
        )
    return midi


def _parse_groups(midi: mido.MidiFile, tempo: _TempoMap):
    """Notes grouped by (track, channel) as (pitch, start, end, velocity), and sustain-pedal edges."""
    groups: dict[tuple[int, int], list[tuple[int, float, float, int]]] = {}
    pedal: list[tuple[float, bool]] = []
    dropped = notes = 0
    for ti, track in enumerate(midi.tracks):
        tick = 0
        open_notes: dict[tuple[int, int], list[tuple[float, int]]] = {}
        for msg in track:
            tick += msg.time
            if msg.type not in ("note_on", "note_off", "control_change"):
                continue
            t = tempo.seconds(tick)
            if msg.type == "control_change":
                if msg.control == SUSTAIN_CC:
                    pedal.append((t, msg.value >= 64))
                continue
            if msg.channel == _DRUM_CHANNEL:
                continue
            k = (msg.channel, msg.note)
            if msg.type == "note_on" and msg.velocity > 0:
                notes += 1
                if notes > MAX_NOTES:
                    raise SongFormatError(f"more than {MAX_NOTES} notes: not a piano piece")
                if open_notes.get(k):  # re-struck while sounding: end the previous one here
                    s, v = open_notes[k].pop(0)
                    groups.setdefault((ti, msg.channel), []).append((msg.note, s, t, v))
                open_notes.setdefault(k, []).append((t, msg.velocity))
            elif open_notes.get(k):
                s, v = open_notes[k].pop(0)
                groups.setdefault((ti, msg.channel), []).append((msg.note, s, t, v))
        end = tempo.seconds(tick)
        for (ch, pitch), starts in open_notes.items():  # never released: end with the track
            for s, v in starts:
                groups.setdefault((ti, ch), []).append((pitch, s, end, v))
    for key in list(groups):
        kept = [n for n in groups[key] if LOWEST_MIDI <= n[0] <= HIGHEST_MIDI]
        dropped += len(groups[key]) - len(kept)
        groups[key] = kept
    return {k: v for k, v in groups.items() if v}, pedal, dropped


def _pedal_intervals(edges: list[tuple[float, bool]], end: float) -> list[tuple[float, float]]:
    """Union of pedal-down intervals (pedal messages may repeat on several channels)."""
    out: list[tuple[float, float]] = []
    down_at: float | None = None
    for t, down in sorted(edges, key=lambda e: e[0]):
        if down and down_at is None:
            down_at = t
        elif not down and down_at is not None:
            if t > down_at:
                out.append((down_at, t))
            down_at = None
    if down_at is not None and end > down_at:
        out.append((down_at, end))
    return out


def _assign_hands(groups: dict) -> dict[tuple[int, int], Hand | None]:
    """Two note groups (tracks or channels) → left/right by mean pitch; otherwise None (split later)."""
    if len(groups) != 2:
        return dict.fromkeys(groups)
    (a, na), (b, nb) = groups.items()
    mean = {a: sum(n[0] for n in na) / len(na), b: sum(n[0] for n in nb) / len(nb)}
    low, high = sorted(groups, key=lambda g: mean[g])
    return {low: "left", high: "right"}


def song_from_midi(path: str | Path, name: str | None = None, trim_silence: bool = True) -> Song:
    """Load any standard MIDI file as a Song.

    Hands: when the notes sit in exactly two tracks (or two channels), the lower-pitched one is the
    left hand; otherwise notes below middle C go to the left hand. ``trim_silence`` shifts the song
    so the first onset is at t = 0 (as PianoMime's demonstrations are aligned). Pitches off the
    88-key range and drum-channel notes are dropped (with a warning for the former).
    """
    path = Path(path)
    midi = _read(path)
    try:
        tempo = _TempoMap(midi)
        groups, pedal, dropped = _parse_groups(midi, tempo)
    except SongFormatError as exc:
        raise SongFormatError(f"{path}: {exc}") from None
    if dropped:
        warnings.warn(f"{path}: dropped {dropped} notes outside the 88-key range", stacklevel=2)
    if not groups:
        raise SongFormatError(f"{path} holds no playable notes")
    hands = _assign_hands(groups)
    raw = [(p, s, e, v, hands[g]) for g, notes in groups.items() for p, s, e, v in notes]
    t0 = min(r[1] for r in raw) if trim_silence else 0.0
    end = max(r[2] for r in raw)
    if end - t0 > MAX_SONG_SECONDS:
        raise SongFormatError(
            f"{path} lasts {end - t0:.4g} s, more than {MAX_SONG_SECONDS:g} s (huge delta times or "
            "tempo?): not a song to play"
        )
    if end <= t0:
        raise SongFormatError(f"{path}: every note ends where it starts (zero duration): nothing to play")
    notes = [
        Note(
            key=p - LOWEST_MIDI,
            start=s - t0,
            end=e - t0,
            velocity=int(v),
            hand=h if h is not None else ("left" if p < SPLIT_PITCH else "right"),
        )
        for p, s, e, v, h in raw
    ]
    notes.sort(key=lambda n: (round(n.start, 6), n.key))  # chords: by key despite tick noise
    sustain = [(max(0.0, s - t0), e - t0) for s, e in _pedal_intervals(pedal, end) if e - t0 > 0]
    return Song(name=name or path.stem, notes=notes, sustain=sustain, source=str(path))


def write_midi(song: Song, path: str | Path, bpm: float = 120.0) -> Path:
    """Write a Song as a type-1 MIDI file, one track per hand (left first), for players/tests."""
    path = Path(path)
    tpb = 480
    midi = mido.MidiFile(type=1, ticks_per_beat=tpb)
    meta = mido.MidiTrack([mido.MetaMessage("set_tempo", tempo=mido.bpm2tempo(bpm), time=0)])
    midi.tracks.append(meta)

    def tick(t: float) -> int:
        return round(t * tpb * bpm / 60.0)

    for ch, hand in enumerate(("left", "right")):
        events = []
        for n in song.notes:
            if (n.hand or ("left" if n.key + LOWEST_MIDI < SPLIT_PITCH else "right")) != hand:
                continue
            events.append((tick(n.end), 0, mido.Message("note_off", note=n.key + LOWEST_MIDI, channel=ch)))
            on = mido.Message("note_on", note=n.key + LOWEST_MIDI, velocity=n.velocity, channel=ch)
            events.append((tick(n.start), 1, on))
        if ch == 0:
            for s, e in song.sustain:
                events.append((tick(s), 1, mido.Message("control_change", control=SUSTAIN_CC, value=127)))
                events.append((tick(e), 0, mido.Message("control_change", control=SUSTAIN_CC, value=0)))
        track = mido.MidiTrack()
        last = 0
        for t, _, msg in sorted(events, key=lambda e: (e[0], e[1])):
            track.append(msg.copy(time=t - last))
            last = t
        midi.tracks.append(track)
    midi.save(str(path))
    return path
