"""Finding songs by name: built-ins, the Rousseau MIDIs, and song directories; ``load_song``."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from apr_hand.assets import rousseau_midi_dir

from apr_sim.world.songs.builtin import BUILTIN_SONGS
from apr_sim.world.songs.midi import song_from_midi
from apr_sim.world.songs.pianomime import is_pianomime_folder, song_from_pianomime
from apr_sim.world.songs.song import Song, SongFormatError, UnknownSongError

SONGS_DIR_ENV = "APR_SONGS_DIR"
# ../shared/data/pianomime next to the repository (this file is src/apr_sim/apr_sim/world/songs/library.py).
DEFAULT_SONGS_DIR = Path(__file__).resolve().parents[5].parent / "shared" / "data" / "pianomime"
ROUSSEAU_NAMES = {"twinkle-twinkle-trimmed": "rousseau_twinkle", "nocturne-trimmed": "rousseau_nocturne"}
_MIDI_SUFFIXES = (".mid", ".midi")


@dataclass(frozen=True)
class SongEntry:
    """A song that can be loaded: its name, where it lives and how to load it."""

    name: str
    location: str
    load: Callable[[], Song]


def search_dirs(songs_dir: str | Path | None = None) -> list[Path]:
    """Song directories, in search order: ``songs_dir``, ``$APR_SONGS_DIR`` (path list), the default."""
    dirs: list[Path] = []
    if songs_dir is not None:
        dirs.append(Path(songs_dir).expanduser())
    dirs += [Path(p).expanduser() for p in os.environ.get(SONGS_DIR_ENV, "").split(os.pathsep) if p]
    dirs.append(DEFAULT_SONGS_DIR)
    out: list[Path] = []
    for d in dirs:
        if d not in out:
            out.append(d)
    return out


def _dir_entries(d: Path) -> list[SongEntry]:
    if not d.is_dir():
        return []
    out = []
    for p in sorted(d.iterdir()):
        if is_pianomime_folder(p):
            out.append(SongEntry(p.name, str(p), lambda p=p: song_from_pianomime(p)))
        elif p.is_file() and p.suffix.lower() in _MIDI_SUFFIXES:
            out.append(SongEntry(p.stem, str(p), lambda p=p: song_from_midi(p)))
    return out


def catalog(songs_dir: str | Path | None = None) -> list[SongEntry]:
    """Every song found: built-ins, the Rousseau MIDIs (if installed), then song directories.

    A name found twice keeps its first entry (earlier directories win).
    """
    entries = [SongEntry(n, "builtin", f) for n, f in BUILTIN_SONGS.items()]
    if (rd := rousseau_midi_dir()) is not None:
        for p in sorted(rd.glob("*.mid")):
            entries.append(
                SongEntry(ROUSSEAU_NAMES.get(p.stem, p.stem), str(p), lambda p=p: song_from_midi(p))
            )
    for d in search_dirs(songs_dir):
        entries += _dir_entries(d)
    seen: dict[str, SongEntry] = {}
    for e in entries:
        seen.setdefault(e.name.lower(), e)
    return list(seen.values())


def list_songs(songs_dir: str | Path | None = None) -> list[str]:
    """Names of all songs ``load_song`` can find."""
    return [e.name for e in catalog(songs_dir)]


def _norm(name: str) -> str:
    return name.lower().replace("-", "_").replace(" ", "_")


def resolve(name: str, songs_dir: str | Path | None = None) -> SongEntry:
    """The entry named ``name``: exact match, else a unique prefix (``stan`` → ``Stan_1``).

    Matching ignores case and treats ``-``, ``_`` and spaces alike.
    """
    entries = catalog(songs_dir)
    want = _norm(name)
    exact = [e for e in entries if _norm(e.name) == want]
    if exact:
        return exact[0]
    prefix = [e for e in entries if _norm(e.name).startswith(want)] if want else []
    if len(prefix) == 1:
        return prefix[0]
    looked = ", ".join(str(d) + ("" if d.is_dir() else " (missing)") for d in search_dirs(songs_dir))
    found = ", ".join(e.name for e in entries)
    what = (
        f"ambiguous song name {name!r} (matches {[e.name for e in prefix]})"
        if prefix
        else f"unknown song {name!r}"
    )
    raise UnknownSongError(
        f"{what}. Songs found: {found}. Looked in: builtin, Rousseau MIDIs "
        f"({rousseau_midi_dir() or 'robopianist wheel not installed'}), {looked}. "
        f"Pass a MIDI file or song folder path, --songs-dir DIR, or set {SONGS_DIR_ENV}."
    )


def load_song(name_or_path: str | Path, songs_dir: str | Path | None = None) -> Song:
    """Load a song by name (see ``list_songs``) or from a path: a MIDI file or a PianoMime folder."""
    p = Path(name_or_path).expanduser()
    if p.exists():
        if p.is_dir():
            return song_from_pianomime(p)
        if p.suffix.lower() in _MIDI_SUFFIXES or p.is_file():
            return song_from_midi(p)
    if isinstance(name_or_path, Path) or os.sep in str(name_or_path) or p.suffix.lower() in _MIDI_SUFFIXES:
        raise SongFormatError(f"song path {p} does not exist")
    return resolve(str(name_or_path), songs_dir).load()
