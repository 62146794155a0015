"""Built-in public-domain pieces, generated in code (no files): short one- and two-hand songs."""

from __future__ import annotations

from collections.abc import Callable

from apr_sim.world.piano_geometry import midi_to_key
from apr_sim.world.songs.song import Hand, Note, Song

_LEGATO = 0.9  # a note sounds for 90 % of its slot, so repeated keys are released in between

# Pitch names of octave 4 (C4 = MIDI 60); a trailing digit picks another octave.
_PC = {"C": 0, "D": 2, "E": 4, "F": 5, "G": 7, "A": 9, "B": 11}


def _pitch(name: str) -> int:
    letter, rest = name[0], name[1:]
    sharp = rest.startswith("#")
    octave = int(rest[1:] if sharp else rest or "4")
    return 12 * (octave + 1) + _PC[letter] + (1 if sharp else 0)


def _line(tokens: str, beat: float, hand: Hand, velocity: int = 80) -> list[Note]:
    """Notes from tokens like ``"C4 E4:2 G4"`` (``:n`` = n beats; ``R`` = rest)."""
    notes, t = [], 0.0
    for tok in tokens.split():
        name, _, beats = tok.partition(":")
        dur = float(beats or 1) * beat
        if name != "R":
            start, end = round(t, 9), round(t + _LEGATO * dur, 9)  # no float noise in onset order
            notes.append(Note(midi_to_key(_pitch(name)), start, end, velocity, hand))
        t += dur
    return notes


def _song(name: str, *lines: list[Note]) -> Song:
    notes = sorted((n for line in lines for n in line), key=lambda n: (n.start, n.key))
    return Song(name=name, notes=notes, source="builtin")


def c_major_scale() -> Song:
    """Right hand: C major scale C4→C6 and back, 0.4 s a note (~11.6 s)."""
    up = ["C", "D", "E", "F", "G", "A", "B"]
    names = [f"{p}4" for p in up] + [f"{p}5" for p in up] + ["C6"]
    tokens = " ".join(names + names[-2::-1])
    return _song("c_major_scale", _line(tokens, 0.4, "right"))


def ode_to_joy() -> Song:
    """Right hand: the theme of Beethoven's Ode to Joy (public domain), 0.5 s a beat (~16 s)."""
    theme = "E E F G G F E D C C D E E:1.5 D:0.5 D:2 E E F G G F E D C C D E D:1.5 C:0.5 C:2"
    return _song("ode_to_joy", _line(theme, 0.5, "right"))


def twinkle_two_hands() -> Song:
    """Twinkle Twinkle Little Star (public domain): melody in the right hand, bass in the left (~19 s)."""
    a = "C C G G A A G:2 F F E E D D C:2 "
    b = "G G F F E E D:2 G G F F E E D:2 "
    bass_a = "C3:2 C3:2 F3:2 C3:2 F3:2 C3:2 G3:2 C3:2 "
    bass_b = "C3:2 F3:2 C3:2 G3:2 C3:2 F3:2 C3:2 G3:2 "
    beat = 0.4
    return _song(
        "twinkle_two_hands",
        _line(a + b + a, beat, "right"),
        _line(bass_a + bass_b + bass_a, beat, "left", velocity=64),
    )


BUILTIN_SONGS: dict[str, Callable[[], Song]] = {
    "c_major_scale": c_major_scale,
    "ode_to_joy": ode_to_joy,
    "twinkle_two_hands": twinkle_two_hands,
}
