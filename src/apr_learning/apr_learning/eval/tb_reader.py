"""Read scalar curves (e.g. ``charts/f1``) from a training run's TensorBoard event files."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np


def event_dirs(run_dir: str | Path) -> list[Path]:
    """Folders under ``run_dir`` (itself included) that hold ``events.out.tfevents.*`` files."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return []
    return sorted({p.parent for p in run_dir.rglob("events.out.tfevents.*")})


def read_scalars(run_dir: str | Path, tags: Sequence[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """tag → (steps, values), sorted by step, for each of ``tags`` logged anywhere under ``run_dir``.

    Every event file is read in full (no reservoir sampling); a step logged twice (a resumed run)
    keeps its last value. Tags never logged are absent from the result.
    """
    from tensorboard.backend.event_processing.event_accumulator import SCALARS, EventAccumulator

    merged: dict[str, dict[int, float]] = {}
    for d in event_dirs(run_dir):
        acc = EventAccumulator(str(d), size_guidance={SCALARS: 0})
        acc.Reload()
        available = set(acc.Tags().get("scalars", []))
        for tag in tags:
            if tag in available:
                for ev in acc.Scalars(tag):
                    merged.setdefault(tag, {})[int(ev.step)] = float(ev.value)
    out = {}
    for tag, by_step in merged.items():
        steps = np.array(sorted(by_step), dtype=np.int64)
        out[tag] = (steps, np.array([by_step[s] for s in steps], dtype=np.float64))
    return out
