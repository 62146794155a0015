"""Atomic, crash-safe checkpoints (tmp + fsync + os.replace) of the whole training state."""

from __future__ import annotations

import os
import random
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch
from apr_capture.durable import fsync_dir

CHECKPOINT_DIR = "checkpoints"
LATEST = "latest.pt"
BEST = "best.pt"
_NUMBERED = re.compile(r"^iter_(\d+)\.pt$")


class CheckpointError(RuntimeError):
    """A checkpoint is missing or unreadable."""


def atomic_torch_save(obj: Any, path: str | Path) -> Path:
    """torch.save to ``path`` so a crash at any instant leaves either the old or the new file.

    Writes a unique tmp file in the same folder, fsyncs it, renames it over ``path`` (atomic on
    POSIX) and fsyncs the folder so the rename itself survives a power cut.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        torch.save(obj, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)
    return path


def rng_state() -> dict[str, Any]:
    """Python, numpy and torch (CPU and CUDA) generator states."""
    state = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),  # noqa: NPY002
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Inverse of rng_state()."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])  # noqa: NPY002 - third-party code may use it
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(run_dir: str | Path, state: dict[str, Any], *, best: bool = False, keep: int = 2) -> Path:
    """Write ``checkpoints/latest.pt`` and ``iter_<k>.pt`` (and ``best.pt``), pruning old numbered ones.

    ``state`` must hold ``iteration`` (the number of completed iterations).
    """
    ckpt_dir = Path(run_dir) / CHECKPOINT_DIR
    it = int(state["iteration"])
    numbered = atomic_torch_save(state, ckpt_dir / f"iter_{it:06d}.pt")
    # latest/best are hard-link-free copies written atomically too (a link would share the inode)
    atomic_torch_save(state, ckpt_dir / LATEST)
    if best:
        atomic_torch_save(state, ckpt_dir / BEST)
    olds = sorted(p for p in ckpt_dir.iterdir() if _NUMBERED.match(p.name))
    for p in olds[: max(0, len(olds) - keep)]:
        p.unlink(missing_ok=True)
    return numbered


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load a checkpoint dict; a truncated or foreign file raises CheckpointError."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} not found")
    try:
        return torch.load(path, map_location=map_location, weights_only=False)
    except Exception as exc:  # torch raises several types on a corrupt zip
        raise CheckpointError(f"checkpoint {path} is unreadable ({exc}); delete it to fall back") from exc


def find_resume_checkpoint(run_dir: str | Path) -> Path | None:
    """The readable checkpoint of a run with the most completed iterations (None if none).

    latest.pt is written after iter_<k>.pt, so a kill between the two leaves the numbered file
    ahead: compare iterations instead of trusting the name.
    """
    ckpt_dir = Path(run_dir) / CHECKPOINT_DIR
    if not ckpt_dir.is_dir():
        return None
    best: tuple[int, Path] | None = None
    for p in [ckpt_dir / LATEST, *sorted(p for p in ckpt_dir.iterdir() if _NUMBERED.match(p.name))]:
        if not p.is_file():
            continue
        try:
            it = int(load_checkpoint(p)["iteration"])
        except (CheckpointError, KeyError, TypeError, ValueError):
            continue
        if best is None or it > best[0]:
            best = (it, p)
    return None if best is None else best[1]
