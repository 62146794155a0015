"""PianoMime song folders: ``<song>/<song>.mid`` + ``<song>_{left,right}_hand_action_list.npy``.

Each npy is float (T, 8, 6) at 20 Hz: columns wrist, thumb, index, middle, ring, little; rows 0–2
world xyz, rows 3–6 a quaternion (unused), row 7 the key (0..87) a finger presses, or −1.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from apr_sim.world.piano_geometry import NUM_KEYS
from apr_sim.world.songs.midi import song_from_midi
from apr_sim.world.songs.song import DEMO_DT, Demonstration, Song, SongFormatError

ACTION_LIST_SHAPE = (8, 6)


def action_list_paths(folder: Path) -> dict[str, Path]:
    """The two demonstration files a PianoMime folder should hold."""
    return {s: folder / f"{folder.name}_{s}_hand_action_list.npy" for s in ("left", "right")}


def is_pianomime_folder(folder: Path) -> bool:
    """Whether ``folder`` holds ``<name>.mid`` (the demonstration files are optional)."""
    return folder.is_dir() and (folder / f"{folder.name}.mid").is_file()


def _load_action_list(path: Path) -> np.ndarray:
    """The (T, 8, 6) float64 action list of ``path``; ``SongFormatError`` for anything else.

    Memory-mapped first: a header that declares more data than the file holds is refused before
    anything is allocated, so a forged file costs at most its own size."""
    try:
        a = np.load(path, allow_pickle=False, mmap_mode="r")
    except Exception as exc:  # ValueError / OSError / EOFError on a broken file
        raise SongFormatError(f"{path} is not a readable .npy file ({exc})") from exc
    if not isinstance(a, np.ndarray):
        raise SongFormatError(f"{path} is an .npz archive, not the .npy array of a PianoMime action list")
    if a.ndim != 3 or a.shape[1:] != ACTION_LIST_SHAPE or a.shape[0] == 0:
        raise SongFormatError(
            f"{path} has shape {a.shape}; a PianoMime action list is (T, 8, 6): columns wrist + 5 "
            "fingertips, rows xyz, quaternion, key index"
        )
    if a.dtype.kind not in "iuf":  # complex, bool, strings, structured records: not coordinates
        raise SongFormatError(f"{path} has dtype {a.dtype}; a PianoMime action list holds real numbers")
    try:
        a = np.array(a, dtype=np.float64)  # off the memory map
    except (OSError, ValueError) as exc:  # the file changed or shrank under the map
        raise SongFormatError(f"{path} is not a readable .npy file ({exc})") from exc
    if not np.isfinite(a).all():
        raise SongFormatError(f"{path} holds {int((~np.isfinite(a)).sum())} non-finite values (NaN/inf)")
    keys = a[:, 7, 1:]
    if np.any(keys != np.round(keys)) or keys.min() < -1 or keys.max() >= NUM_KEYS:
        raise SongFormatError(f"{path}: row 7 must hold key indices 0..{NUM_KEYS - 1} or -1")
    return a.astype(np.float64)


def load_demonstration(folder: Path) -> Demonstration | None:
    """The folder's two-hand demonstration, or None when it has no action lists."""
    paths = action_list_paths(folder)
    present = {s: p.is_file() for s, p in paths.items()}
    if not any(present.values()):
        return None
    if not all(present.values()):
        missing = [str(p) for s, p in paths.items() if not present[s]]
        raise SongFormatError(f"{folder}: demonstration incomplete, missing {missing}")
    left, right = (_load_action_list(paths[s]) for s in ("left", "right"))
    if left.shape[0] != right.shape[0]:
        raise SongFormatError(
            f"{folder}: left/right action lists differ in length ({left.shape[0]} vs {right.shape[0]})"
        )
    both = np.stack([left, right], axis=1)  # (T, 2, 8, 6)
    return Demonstration(
        fingertips=np.ascontiguousarray(both[:, :, 0:3, 1:6].transpose(0, 1, 3, 2)),  # (T, 2, 5, 3)
        wrists=np.ascontiguousarray(both[:, :, 0:3, 0]),
        fingering=both[:, :, 7, 1:6].astype(np.int64),
        dt=DEMO_DT,
    )


def song_from_pianomime(folder: str | Path) -> Song:
    """Load a PianoMime folder: the MIDI's notes (first onset at t = 0, as the demonstration) + demo."""
    folder = Path(folder)
    if not is_pianomime_folder(folder):
        raise SongFormatError(f"{folder} is not a song folder: expected {folder / (folder.name + '.mid')}")
    song = song_from_midi(folder / f"{folder.name}.mid", name=folder.name, trim_silence=True)
    return replace(song, demonstration=load_demonstration(folder), source=str(folder))
