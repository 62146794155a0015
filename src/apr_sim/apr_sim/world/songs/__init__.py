"""Songs: MIDI files, built-in pieces, Rousseau MIDIs and PianoMime folders → notes and goal rolls."""

from apr_sim.world.songs.builtin import BUILTIN_SONGS
from apr_sim.world.songs.library import (
    DEFAULT_SONGS_DIR,
    SONGS_DIR_ENV,
    SongEntry,
    catalog,
    list_songs,
    load_song,
    search_dirs,
)
from apr_sim.world.songs.midi import song_from_midi, write_midi
from apr_sim.world.songs.pianomime import song_from_pianomime
from apr_sim.world.songs.roll import (
    CONTROL_DT,
    LOOKAHEAD,
    ROLL_DIM,
    SUSTAIN_COLUMN,
    goal_roll,
    goal_window,
    num_steps,
)
from apr_sim.world.songs.song import (
    Demonstration,
    Hand,
    Note,
    Song,
    SongError,
    SongFormatError,
    UnknownSongError,
)

__all__ = [
    "BUILTIN_SONGS",
    "CONTROL_DT",
    "DEFAULT_SONGS_DIR",
    "LOOKAHEAD",
    "ROLL_DIM",
    "SONGS_DIR_ENV",
    "SUSTAIN_COLUMN",
    "Demonstration",
    "Hand",
    "Note",
    "Song",
    "SongEntry",
    "SongError",
    "SongFormatError",
    "UnknownSongError",
    "catalog",
    "goal_roll",
    "goal_window",
    "list_songs",
    "load_song",
    "num_steps",
    "search_dirs",
    "song_from_midi",
    "song_from_pianomime",
    "write_midi",
]
