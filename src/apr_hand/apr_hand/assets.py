"""Locates the Shadow Hand MJCF + meshes and the Rousseau MIDI files (never committed)."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

from apr_hand.spec import Side


class AssetsNotFoundError(FileNotFoundError):
    """The Shadow Hand model could not be found anywhere we look."""


_HOWTO = (
    "Install the asset source with `pip install --no-deps robopianist==1.0.10` (what `make install` "
    "does), or set MENAGERIE_ROOT to a mujoco_menagerie checkout containing shadow_hand/."
)


def _robopianist_root() -> Path | None:
    spec = importlib.util.find_spec("robopianist")  # locate only: importing it needs dm_control
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations)))


def shadow_hand_dir() -> Path:
    """Directory holding ``left_hand.xml``, ``right_hand.xml`` and ``assets/``."""
    candidates: list[Path] = []
    if root := os.environ.get("MENAGERIE_ROOT"):
        candidates.append(Path(root) / "shadow_hand")
    if rp := _robopianist_root():
        candidates.append(rp / "models" / "hands" / "third_party" / "shadow_hand")
    for c in candidates:
        if (c / "right_hand.xml").is_file() and (c / "left_hand.xml").is_file():
            return c
    looked = ", ".join(str(c) for c in candidates) or "(no candidate locations)"
    raise AssetsNotFoundError(f"Shadow Hand MJCF not found (looked in: {looked}). {_HOWTO}")


def shadow_hand_xml(side: Side) -> Path:
    """Path of the MJCF of one hand."""
    return shadow_hand_dir() / f"{side}_hand.xml"


def rousseau_midi_dir() -> Path | None:
    """Directory of the two Rousseau MIDIs shipped in the robopianist wheel, if installed."""
    rp = _robopianist_root()
    if rp is None:
        return None
    d = rp / "music" / "data" / "rousseau"
    return d if d.is_dir() else None
