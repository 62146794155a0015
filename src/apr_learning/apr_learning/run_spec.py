"""One run of the experiment grid: its cell (``RunSpec``: song, method, seed), its folder, its
status on disk and its ``apr_learning.train`` command line. The grid runners, local
(``apr_learning.experiment``) and Ray (``apr_learning.ray_grid``), both build on this module.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path


class ExperimentError(RuntimeError):
    """A grid that cannot run or be evaluated (bad arguments, a failed run)."""


@dataclass(frozen=True)
class RunSpec:
    """One cell of the grid."""

    song: str
    method: str
    seed: int

    def run_dir(self, out: Path) -> Path:
        return out / "runs" / slug(self.song) / self.method / f"seed{self.seed}"


def slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in Path(text).stem) or "song"


def grid(songs: Sequence[str], methods: Sequence[str], seeds: Sequence[int]) -> list[RunSpec]:
    """Every (song, method, seed), songs outermost (one song's table completes first)."""
    return [RunSpec(s, m, k) for s in songs for k in seeds for m in methods]


def run_status(run_dir: Path) -> str:
    """``done`` (policy.pt exported: the trainer finished), ``partial`` (checkpoints) or ``new``."""
    if (run_dir / "policy.pt").is_file():
        return "done"
    ckpts = run_dir / "checkpoints"
    if ckpts.is_dir() and any(ckpts.glob("*.pt")):
        return "partial"
    return "new"


def train_command(spec: RunSpec, args: argparse.Namespace, run_dir: Path) -> list[str]:
    """The ``apr_learning.rl.train`` command line of one run (fresh, or ``--resume``)."""
    cmd = [sys.executable, "-m", "apr_learning.train", "--no-progress"]
    if run_status(run_dir) == "partial":
        return cmd + ["--resume", str(run_dir)]
    cmd += ["--song", spec.song, "--method", spec.method, "--seed", str(spec.seed), "--out", str(run_dir)]
    cmd += ["--preset", args.preset]
    if args.songs_dir:
        cmd += ["--songs-dir", str(args.songs_dir)]
    if args.reference:
        cmd += ["--reference", str(args.reference)]
    for flag in ("iterations", "num_envs", "num_workers", "device", "env_backend"):
        value = getattr(args, flag, None)
        if value is not None:
            cmd += [f"--{flag.replace('_', '-')}", str(value)]
    for item in getattr(args, "set", None) or []:
        cmd += ["--set", item]
    return cmd
