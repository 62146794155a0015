"""The command line of ``python -m apr_learning.train``, generated from ``TrainConfig``'s types.

Every leaf of the config tree is a flag (``--ppo.learning-rate 1e-4``, ``--apr.w-style 0.3``,
``--env.physics.distal-coupling true``), a ``--set KEY=VALUE`` key (``--set ppo.num_envs=8``) and a
key of a ``--config run.yaml`` file; values are YAML, typed and checked by the field's annotation
(``rl.config_tree``). Precedence: preset < --config < flags < --set. A few short flags stay for the
values people set most (``--iterations``, ``--num-envs``, ``--num-workers``, ``--device``,
``--env-backend``), and the flat keys of earlier versions are accepted with a note naming the new key.

Why argparse generated from the dataclasses rather than tyro: the tree already holds every type,
default and docstring; argparse adds no dependency to the ament package, and keeps ``--set`` and
``--config`` (YAML, the run folder's own format) working next to the flags, with old spellings.
"""

from __future__ import annotations

import argparse
import textwrap
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from apr_learning.methods import import_methods, method_class, method_names
from apr_learning.rl.config import (
    PRESETS,
    ConfigError,
    TrainConfig,
    config_from_values,
    load_config,
    read_config_file,
)
from apr_learning.rl.config_tree import Text, flatten, leaves, type_name

SHORT_FLAGS = {
    "iterations": "ppo.num_iterations",
    "num-envs": "ppo.num_envs",
    "num-workers": "run.num_workers",
    "device": "run.device",
    "env-backend": "run.env_backend",
}
"""Short spellings of the most used flags (not deprecated: the long ones are generated)."""
_NOT_FLAGS = ("preset", "imports", "method")  # flags of their own below


def cli_leaves() -> dict[str, Any]:
    """{dotted key: Leaf} of every flag: the tree, and every registered method's settings."""
    base = {leaf.path: leaf for leaf in leaves(PRESETS["paper"])}
    out = {p: leaf for p, leaf in base.items() if p.partition(".")[0] != PRESETS["paper"].method}
    for name in method_names():
        out |= {f"{name}.{leaf.path}": leaf for leaf in leaves(method_class(name).Settings())}
    return {p: leaf for p, leaf in out.items() if p not in _NOT_FLAGS}


def flag_of(path: str) -> str:
    return "--" + path.replace("_", "-")


def config_help() -> str:
    """The ``--set`` keys for ``--help``: key, type, default and what each one is."""
    lines = ["TrainConfig keys (--set KEY=VALUE, the flag --KEY VALUE, or keys of a --config YAML file):"]
    for path, leaf in cli_leaves().items():
        text = f"{path} ({type_name(leaf.type)}, default {leaf.default!r}): {leaf.doc}"
        lines.append(textwrap.fill(text, 108, initial_indent="  ", subsequent_indent="      "))
    return "\n".join(lines)


def parse_set(items: Sequence[str] | None) -> dict[str, Text]:
    """``["ppo.num_envs=8", "policy.hidden_sizes=[256, 128]"]`` → {key: value text}, typed later by
    the key's field (YAML for typed fields)."""
    out: dict[str, Text] = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r}: write KEY=VALUE, e.g. --set ppo.num_envs=8")
        out[key.strip()] = Text(text)
    return out


def import_flagged_methods(argv: Sequence[str] | None) -> None:
    """Import the ``--import`` modules of a command line before its parser is built, so that the
    methods they register are ``--method`` choices (``train`` and the experiment grid); a bad one
    exits with its error."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--import", dest="imports", action="append", default=[])
    try:
        for spec in pre.parse_known_args(argv)[0].imports:
            import_methods(spec)
    except ConfigError as exc:
        raise SystemExit(f"error: {exc}") from exc


def train_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m apr_learning.train`` (every flag with its help)."""
    ap = argparse.ArgumentParser(
        prog="python -m apr_learning.train",
        usage="%(prog)s --song S --method M --out DIR [--preset P] [--set KEY=VALUE ...] | --resume DIR",
        description="Residual PPO with a posture method (APR, PianoMime tracking, task only, or your own)",
        epilog=config_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    run = ap.add_argument_group("the run")
    run.add_argument("--method", choices=method_names(), default=None, help="the method to train")
    run.add_argument("--out", default=None, help="run folder (config, checkpoints, tb, policy.pt)")
    run.add_argument("--preset", choices=tuple(PRESETS), default=None,
                     help="base values (default: the --config file's preset, else paper)")  # fmt: skip
    run.add_argument(
        "--resume", default=None, help="continue the run in this folder from its newest checkpoint"
    )
    run.add_argument("--config", default=None, metavar="RUN.YAML",
                     help="YAML file of TrainConfig keys (another run's config.yaml works)")  # fmt: skip
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="set any TrainConfig key (repeatable, YAML values; keys below)")  # fmt: skip
    run.add_argument("--import", dest="imports", action="append", default=[], metavar="MODULE",
                     help="import a module or .py file that registers a method (repeatable)")  # fmt: skip
    run.add_argument("--no-progress", action="store_true", help="no tqdm bar (logs still go to TensorBoard)")
    short = {v: k for k, v in SHORT_FLAGS.items()}
    groups: dict[str, argparse._ArgumentGroup] = {}
    for path, leaf in cli_leaves().items():
        head = path.partition(".")[0] if "." in path else "what is trained"
        group = groups.get(head) or groups.setdefault(head, ap.add_argument_group(head))
        names = [flag_of(path)] + ([f"--{short[path]}"] if path in short else [])
        choices = f" {{{','.join(map(str, leaf.choices))}}}" if leaf.choices else ""
        group.add_argument(*names, dest=f"leaf:{path}", type=Text, default=None, metavar="V",
                           help=f"{leaf.doc.split('. ')[0]}{choices} (default {leaf.default!r})")  # fmt: skip
    return ap


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The parsed command line, after the ``--import`` modules registered their methods."""
    import_flagged_methods(argv)
    return train_parser().parse_args(argv)


def config_from_args(args: argparse.Namespace) -> tuple[TrainConfig, Path, bool]:
    """(config, run folder, resume?) of a parsed command line; ConfigError naming a bad value."""
    flags = {k.partition(":")[2]: v for k, v in vars(args).items() if k.startswith("leaf:") and v is not None}
    if args.method is not None:
        flags["method"] = args.method
    set_values = parse_set(args.set)
    if args.resume:
        cfg = load_config(args.resume, imports=args.imports)
        values = flags | set_values
        if values.get("method", cfg.method) != cfg.method:
            raise ConfigError(f"--resume {args.resume} trains {cfg.method!r}: its method cannot change")
        return config_from_values(cfg.preset, values, base=cfg), Path(args.resume), True
    file_values = read_config_file(args.config) if args.config else {}
    file_values.pop("imports", None)  # recorded only: code is imported from the command line alone
    preset = args.preset or file_values.pop("preset", None) or "paper"
    file_values.pop("preset", None)
    method = flags.get("method", set_values.get("method", file_values.get("method")))
    # Another run's config.yaml works as a base for a different method: its method's section is skipped.
    others = set(method_names()) - {method}
    file_flat = {
        k: v for k, v in flatten(file_values).items() if "." not in k or k.partition(".")[0] not in others
    }
    values = file_flat | flags | set_values
    if not args.out or not values.get("song") or not values.get("method"):
        raise ConfigError(
            "--song, --method (or a --config with song and method) and --out are required "
            "(or --resume runs/NAME)"
        )
    run_dir = Path(args.out)
    if (run_dir / "checkpoints").is_dir() and any((run_dir / "checkpoints").iterdir()):
        raise ConfigError(f"{run_dir} already holds checkpoints: pass --resume {run_dir} or a new --out")
    cfg = config_from_values(str(preset), values)
    if args.imports:
        cfg = config_from_values(cfg.preset, {"imports": list(args.imports)}, base=cfg)
    return cfg, run_dir, False


def run_from_cli(argv: Sequence[str] | None, train: Callable[..., dict[str, Any]]) -> int:
    """Parse, build the backend's envs, ``train``; errors of the user's making exit with a message."""
    from apr_sim.world.songs import SongError

    from apr_learning.dataset.build import ReferenceDatasetError
    from apr_learning.rl.checkpoint import CheckpointError

    args = parse_args(argv)
    envs = eval_env = None
    try:
        cfg, run_dir, resume = config_from_args(args)
        run_dir.mkdir(parents=True, exist_ok=True)
        if cfg.run.env_backend != "shm":  # the default backend is built inside train()
            envs, eval_env = backend_envs(cfg)
        scalars = train(
            cfg, run_dir, resume=resume, progress=not args.no_progress, envs=envs, eval_env=eval_env
        )
    except (ConfigError, CheckpointError, ReferenceDatasetError, SongError) as exc:
        raise SystemExit(f"error: {exc}") from exc
    finally:
        if envs is not None:
            envs.close()
    f1 = scalars.get("charts/f1_eval", scalars.get("charts/f1_train", float("nan")))
    print(f"done: {run_dir} (last F1 {f1:.3f})")
    return 0


def backend_envs(cfg: TrainConfig):
    """(training envs of ``cfg.run.env_backend``, evaluation PianoEnv) for a non-default backend."""
    from apr_sim.env.piano_env import PianoEnv
    from apr_sim.vec.vec_backends import make_vec_env

    extra = {}
    if cfg.run.env_backend == "warp":  # the worlds live where the networks do
        from apr_learning.rl.device import resolve_device

        extra["device"] = resolve_device(cfg.run.device)
    envs = make_vec_env(cfg.run.env_backend, cfg.song, cfg.ppo.num_envs, cfg.workers, songs_dir=cfg.songs_dir,
                        config=cfg.env, **extra)  # fmt: skip
    return envs, PianoEnv(cfg.song, songs_dir=cfg.songs_dir, config=cfg.env)
