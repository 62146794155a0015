"""Every TrainConfig field from the command line: ``--set key=value``, ``--config run.yaml``, field help."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
from functools import cache
from pathlib import Path
from typing import Any

import yaml

from apr_learning.rl.config import ENV_BACKENDS, PRESETS, ConfigError, TrainConfig, coerce

_DEFAULTS = TrainConfig()


@cache
def field_docs() -> dict[str, str]:
    """{field: the first line of its attribute docstring} of every TrainConfig field."""
    tree = ast.parse(inspect.getsource(TrainConfig))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, nxt in zip(body, body[1:], strict=False):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
                docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs


def config_help() -> str:
    """The ``--set`` keys for ``--help``: name, default and what each one is."""
    lines = ["TrainConfig fields (--set KEY=VALUE, or keys of a --config YAML file):"]
    for f in dataclasses.fields(TrainConfig):
        default = getattr(_DEFAULTS, f.name)
        text = f"{f.name} (default {default!r}): {field_docs().get(f.name, '')}"
        lines.append(textwrap.fill(text, 108, initial_indent="  ", subsequent_indent="      "))
    return "\n".join(lines)


def parse_set(items: list[str] | None) -> dict[str, Any]:
    """``["num_envs=8", "hidden_sizes=[256, 128]"]`` → typed values (YAML syntax for each value)."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r}: write KEY=VALUE, e.g. --set num_envs=8")
        try:
            value = yaml.safe_load(text) if text.strip() else None
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {item!r}: the value is not YAML ({exc})") from exc
        out[key.strip()] = coerce(key.strip(), value)
    return out


def load_config_file(path: str | Path) -> dict[str, Any]:
    """The TrainConfig fields of a YAML file (a run's config.yaml works), typed and checked."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"--config {path} not found: give a YAML file of TrainConfig fields")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ConfigError(f"--config {path} is not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(
            f"--config {path} must hold a mapping of TrainConfig fields, got {type(data).__name__}"
        )
    return {k: coerce(k, v) for k, v in data.items()}


def apply(cfg: TrainConfig, values: dict[str, Any]) -> TrainConfig:
    """Set ``values`` on ``cfg`` and validate it again."""
    for k, v in values.items():
        setattr(cfg, k, coerce(k, v))
    return cfg.validate()


def backend_envs(cfg: TrainConfig, env_cfg: Any):
    """(training envs of ``cfg.env_backend``, evaluation PianoEnv) for a non-default backend."""
    from apr_sim.env.piano_env import PianoEnv
    from apr_sim.vec.vec_backends import make_vec_env

    extra = {}
    if cfg.env_backend == "warp":  # the worlds live where the networks do
        from apr_learning.rl.device import resolve_device

        extra["device"] = resolve_device(cfg.device)
    envs = make_vec_env(
        cfg.env_backend, cfg.song, cfg.num_envs, cfg.workers, songs_dir=cfg.songs_dir, config=env_cfg, **extra
    )
    return envs, PianoEnv(cfg.song, songs_dir=cfg.songs_dir, config=env_cfg)


def train_parser(presets: tuple[str, ...] = PRESETS) -> argparse.ArgumentParser:
    """The argument parser of ``python -m apr_learning.train`` (every flag with its help)."""
    ap = argparse.ArgumentParser(
        prog="python -m apr_learning.train",
        description="Residual PPO + APR trainer (and PianoMime / task baselines)",
        epilog=config_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--song", default=None, help="song name or MIDI path (apr_sim.world.songs)")
    ap.add_argument("--method", choices=("apr", "pianomime", "task"), default=None, help="method to train")
    ap.add_argument("--reference", default=None, help="APR reference transitions (npz from apr_dataset)")
    ap.add_argument("--out", default=None, help="run folder (config, checkpoints, tb, policy.pt)")
    ap.add_argument("--preset", choices=presets, default=None,
                    help="base values (default: the --config file's preset, else paper)")  # fmt: skip
    ap.add_argument("--songs-dir", default=None, help="extra songs folder (e.g. PianoMime's)")
    ap.add_argument(
        "--resume", default=None, help="continue the run in this folder from its newest checkpoint"
    )
    ap.add_argument("--seed", type=int, default=None, help="seed of torch, numpy and the envs")
    ap.add_argument("--device", choices=("auto", "cpu", "cuda"), default=None, help="auto: CUDA when present")
    ap.add_argument("--iterations", type=int, default=None, help="override num_iterations")
    ap.add_argument("--num-envs", type=int, default=None, help="override num_envs")
    ap.add_argument("--num-workers", type=int, default=None, help="env processes (default: all cores)")
    ap.add_argument("--env-backend", choices=ENV_BACKENDS, default=None,
                    help="envs: processes (shm, default), Ray actors (ray) or MuJoCo Warp worlds "
                         "batched on --device (warp)")  # fmt: skip
    ap.add_argument("--config", default=None, metavar="RUN.YAML",
                    help="YAML file of TrainConfig fields (another run's config.yaml works)")  # fmt: skip
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="set any TrainConfig field (repeatable, YAML values; keys below)")  # fmt: skip
    ap.add_argument("--no-progress", action="store_true", help="no tqdm bar (logs still go to TensorBoard)")
    return ap
