"""One run of the experiment grid: its cell (``RunSpec``: song, method, seed), its folder, its
status on disk and its ``apr_learning.train`` command line. The grid runners, local
(``apr_learning.experiment``) and Ray (``apr_learning.ray_grid``), both build on this module.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from apr_learning.methods import method_names
from apr_learning.rl.config import ConfigError, TrainConfig, config_from_values, expand_legacy, resolve_key
from apr_learning.rl.config_tree import Text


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


@dataclass(frozen=True)
class GridConfig:
    """What every new run of a grid shares: the preset and the TrainConfig values set on top of it
    (``--set`` keys and the grid's flags). A method's own keys (``apr.w_style``) reach its runs only."""

    preset: str = "cpu"
    songs_dir: str | None = None
    reference: str | None = None
    values: Mapping[str, Any] = field(default_factory=dict)
    """TrainConfig keys (dotted, or the flat keys of earlier versions) -> values (typed, or
    command-line text typed by the key's field)."""

    def overrides_for(self, method: str) -> dict[str, Any]:
        """``values`` as dotted keys of ``method``'s config (other methods' keys left out)."""
        probe = self.config_for(RunSpec("probe", method, 1), check=False)
        by_path, out = probe.leaves(), {}
        for key, value in expand_legacy(self.values).items():
            head = key.partition(".")[0]
            if head in method_names() and head != method:
                continue
            path = resolve_key(key, probe, by_path)
            if path is not None:
                out[path] = value
        return out

    def config_for(self, spec: RunSpec, check: bool = True) -> TrainConfig:
        """The TrainConfig a new run of ``spec`` trains with (ConfigError naming a bad value)."""
        base = {"song": spec.song, "method": spec.method, "seed": spec.seed, "songs_dir": self.songs_dir,
                "reference": self.reference}  # fmt: skip
        if not check:
            return config_from_values(self.preset, base, quiet=True)
        return config_from_values(self.preset, base | self.overrides_for(spec.method), quiet=True)

    def with_values(self, **values: Any) -> GridConfig:
        """A copy with more (dotted) values set."""
        return replace(self, values={**self.values, **values})

    def check(self, specs: Sequence[RunSpec]) -> None:
        """Every run's config is valid (before any starts); ExperimentError naming the first bad one."""
        for spec in {(s.method): s for s in specs}.values():
            try:
                self.config_for(spec)
            except ConfigError as exc:
                raise ExperimentError(f"{spec.method} runs: {exc}") from exc


def _cli_value(value: Any) -> str:
    if isinstance(value, Text):
        return str(value)
    return (
        yaml.safe_dump(list(value) if isinstance(value, tuple) else value, default_flow_style=True)
        .strip()
        .removesuffix("...")
        .strip()
    )


def train_command(spec: RunSpec, grid: GridConfig, run_dir: Path) -> list[str]:
    """The ``apr_learning.rl.train`` command line of one run (fresh, or ``--resume``)."""
    cmd = [sys.executable, "-m", "apr_learning.train", "--no-progress"]
    overrides = grid.overrides_for(spec.method)
    for module in overrides.pop("imports", None) or ():  # the modules that register methods
        cmd += ["--import", str(module)]
    if run_status(run_dir) == "partial":
        return cmd + ["--resume", str(run_dir)]
    cmd += ["--song", spec.song, "--method", spec.method, "--seed", str(spec.seed), "--out", str(run_dir)]
    cmd += ["--preset", grid.preset]
    if grid.songs_dir:
        cmd += ["--songs-dir", str(grid.songs_dir)]
    if grid.reference:
        cmd += ["--reference", str(grid.reference)]
    for key, value in overrides.items():
        cmd += ["--set", f"{key}={_cli_value(value)}"]
    return cmd
