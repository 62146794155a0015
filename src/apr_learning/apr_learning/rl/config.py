"""The trainer's typed configuration: one tree of frozen dataclasses, paper defaults, presets as
values, and its YAML in the run folder.

    TrainConfig                 what is trained: song, method, reference, seed, preset
    ├── ppo:    PPOConfig       rollout sizes and the PPO update (paper: 24 x 512, 2000 iterations)
    ├── policy: PolicyConfig    the actor-critic (paper: FC 1024-256)
    ├── <method>: Settings      the running method's own settings, under its name (``apr.w_style``)
    ├── env:    EnvConfig       the real ``apr_sim.env.config.EnvConfig`` (α is ``env.residual_scale``)
    ├── eval:   EvalConfig      the periodic deterministic evaluation
    └── run:    RunConfig       where it runs: device, env backend, workers, checkpoints

Every leaf is a dotted key of ``--set KEY=VALUE`` and of a ``--config`` YAML file, and has a flag
(``rl.train_cli``); all of it is generated from these annotations by ``rl.config_tree``. Keys of
the flat config before this tree (``num_envs``, ``w_style``, ``env_overrides``, ...) still load:
old run folders' ``config.yaml`` files resume, and the CLI accepts them with a note naming the new key.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from apr_hand.atomic_file import atomic_write
from apr_sim.env.config import EnvConfig
from apr_sim.vec.vec_backends import ENV_BACKENDS

from apr_learning.methods.registry import import_methods, method_class, method_names
from apr_learning.rl.config_tree import (
    ConfigError,
    Leaf,
    Text,
    flatten,
    leaves,
    replace_paths,
    shown,
    to_dict,
    unknown_key_message,
)

__all__ = ["ENV_BACKENDS", "PRESETS", "ConfigError", "TrainConfig"]

CONFIG_FILE = "config.yaml"
DEVICES = ("auto", "cpu", "cuda")


def choices(values: Iterable[Any]) -> dict[str, Any]:
    return {"choices": tuple(values)}


@dataclass(frozen=True)
class PPOConfig:
    """Rollout sizes and the PPO update (paper: clip 0.2, lr 3e-4 x 0.999 per iteration, GAE)."""

    num_envs: int = 24
    """Parallel environments (paper)."""
    num_steps: int = 512
    """Control steps per env per rollout (paper)."""
    num_iterations: int = 2000
    """Rollout -> method update -> PPO update iterations (paper)."""
    learning_rate: float = 3e-4
    """Adam learning rate at iteration 0 (paper)."""
    lr_decay: float = 0.999
    """Exponential decay of the learning rate per iteration (paper): lr_k = lr·decay^k."""
    clip_coef: float = 0.2
    """ε_clip of Eq. ppo (paper)."""
    gamma: float = 0.99
    """Discount; 0.99 gives a ~5 s horizon at 20 Hz, long enough to prepare the next chord."""
    gae_lambda: float = 0.95
    """λ_GAE; the usual PPO value (Schulman et al.) trading bias for variance."""
    update_epochs: int = 5
    """PPO epochs over each rollout; 5 keeps approx-KL small with 12k-sample batches."""
    num_minibatches: int = 4
    """Minibatches per epoch (paper batch 24x512 -> 3072 samples each)."""
    ent_coef: float = 0.0
    """Entropy bonus; 0 as in most continuous-control PPO (σ is learned and α already bounds it)."""
    vf_coef: float = 0.5
    """Weight of the value loss in the shared PPO objective (CleanRL default)."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip for the actor-critic (CleanRL default)."""
    norm_adv: bool = True
    """Standardise advantages per minibatch."""
    clip_vloss: bool = True
    """PPO-style clipped value loss."""
    target_kl: float | None = None
    """Stop the epoch loop early when approx-KL exceeds this (None: never)."""
    w_task: float = 1.0
    """w_G of Eq. total_reward; r^G is ~[0, 1.5] per step so 1 keeps it the main driver."""

    def validate(self) -> None:
        for name in ("num_envs", "num_steps", "num_iterations", "update_epochs", "num_minibatches"):
            if getattr(self, name) < 1:
                raise ConfigError(f"ppo.{name} must be >= 1, got {getattr(self, name)}")
        if (self.num_envs * self.num_steps) % self.num_minibatches:
            raise ConfigError(
                f"num_envs*num_steps ({self.num_envs * self.num_steps}) must be divisible by "
                f"num_minibatches ({self.num_minibatches})"
            )
        if not 0.0 < self.gamma <= 1.0 or not 0.0 <= self.gae_lambda <= 1.0:
            raise ConfigError(f"need 0<gamma<=1 and 0<=gae_lambda<=1, got {self.gamma}, {self.gae_lambda}")

    def update_settings(self) -> dict[str, Any]:
        """The keyword arguments of ``ppo.ppo_update`` this config sets."""
        names = ("num_minibatches", "clip_coef", "vf_coef", "ent_coef", "max_grad_norm", "norm_adv",
                 "clip_vloss", "target_kl")  # fmt: skip
        return {"epochs": self.update_epochs, **{k: getattr(self, k) for k in names}}


@dataclass(frozen=True)
class PolicyConfig:
    """The Gaussian residual policy and its critic."""

    hidden_sizes: tuple[int, ...] = (1024, 256)
    """Hidden widths of the actor and of the critic MLP (separate trunks) (paper)."""
    init_log_std: float = -1.5
    """Initial log σ of the Gaussian residual δa: σ≈0.22. With the residual scaled by α·(each
    actuator's ctrl range) (``env.residual_mode``), α·σ is 0.66 % of a range: ≈2 mm on the 0.3 m
    forearm depth slide, ≈0.01 rad on a finger flexion actuator. Chosen (in the earlier world, with
    absolute residuals) because σ≈0.6 let exploration alone drop the rollout F1 far below the
    prior's; not re-tuned since."""
    normalize_obs: bool = True
    """Running mean/std observation normalisation (frozen into the exported policy)."""
    clip_action: float = 1.0
    """Residuals are clipped to ±clip_action before the env (the Gaussian is unbounded)."""

    def validate(self) -> None:
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            raise ConfigError(f"policy.hidden_sizes must be integers >= 1, got {list(self.hidden_sizes)}")
        if self.clip_action <= 0:
            raise ConfigError(f"policy.clip_action must be > 0, got {self.clip_action}")


@dataclass(frozen=True)
class EvalConfig:
    """The deterministic evaluation episodes during training."""

    every: int = 50
    """Run a deterministic evaluation episode every N iterations (and at the end)."""
    episodes: int = 1
    """Deterministic evaluation episodes each time (the env is deterministic: 1 is enough)."""
    max_steps: int = 0
    """Cap on the control steps of an evaluation episode; 0 plays the whole song."""

    def validate(self) -> None:
        if self.every < 1 or self.episodes < 1 or self.max_steps < 0:
            raise ConfigError("eval.every and eval.episodes must be >= 1, eval.max_steps >= 0")


@dataclass(frozen=True)
class RunConfig:
    """Where and how the run executes; none of it changes what is learned for a seed on a CPU."""

    device: str = field(default="auto", metadata=choices(DEVICES))
    """``cpu``, ``cuda`` or ``auto`` (CUDA when present)."""
    env_backend: str = field(default="shm", metadata=choices(ENV_BACKENDS))
    """Where the envs run: ``shm`` (processes on this machine, shared-memory arrays), ``ray`` (Ray
    actors on any node of the cluster; same observations and rewards for a seed) or ``warp`` (all
    envs batched on ``device`` with MuJoCo Warp, ``apr_sim.batched.warp_env``; the rollout then
    stays on that device)."""
    num_workers: int = 0
    """Env worker processes; 0 means os.cpu_count() (all cores), capped at num_envs."""
    rollout_groups: int = 2
    """Env row groups of the pipelined rollout (``collect.py``): the policy samples one group's
    actions while the workers step the other. 1 is CleanRL's synchronous loop; the transitions are
    the same either way (only the order of the action noise draws differs)."""
    checkpoint_every: int = 25
    """Write ``checkpoints/latest.pt`` every N iterations (and the best-F1 one on each eval)."""
    keep_checkpoints: int = 2
    """Numbered checkpoints kept besides latest/best (older ones are deleted)."""

    def validate(self) -> None:
        if self.rollout_groups < 1 or self.checkpoint_every < 1 or self.num_workers < 0:
            raise ConfigError(
                "run.rollout_groups and run.checkpoint_every must be >= 1, run.num_workers >= 0"
            )
        if self.keep_checkpoints < 0:
            raise ConfigError(f"run.keep_checkpoints must be >= 0, got {self.keep_checkpoints}")


@dataclass(frozen=True)
class TrainConfig:
    """Every knob of one training run. Paper values are marked (paper); the rest are our choices,
    each with a one-line reason. Saved as ``config.yaml`` in the run folder, reloaded by ``--resume``."""

    song: str = "stan"
    """Song name or MIDI path, resolved by ``apr_sim.world.songs.load_song``."""
    songs_dir: str | None = None
    """Extra folder of songs for ``load_song`` (None: built-in pieces only)."""
    method: str = "apr"
    """A registered method (``apr_learning.methods``): ``apr`` (r^G + APR style reward),
    ``pianomime`` (r^G + fingertip tracking), ``task`` (r^G), or your own."""
    reference: str | None = None
    """Reference transition dataset (npz) of human posture; required by methods that learn from it (APR)."""
    seed: int = 1
    """Seeds torch, numpy, python and the envs; CPU runs are reproducible for a seed."""
    preset: str = "paper"
    """Name of the preset these values came from (recorded for the run folder)."""
    imports: tuple[str, ...] = ()
    """Modules (or .py files) imported to register the method (``--import``); recorded, never
    imported from a config file: resuming asks for ``--import`` again."""
    method_settings: Any = field(default=None, metadata={"key_from": "method"})
    """The method's own settings (its ``Settings`` dataclass), keyed by the method's name."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """Rollout sizes and the PPO update."""
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    """The actor-critic."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """The piano env (``apr_sim.env.config.EnvConfig``), passed to every backend as it is."""
    eval: EvalConfig = field(default_factory=EvalConfig)
    """Periodic deterministic evaluation."""
    run: RunConfig = field(default_factory=RunConfig)
    """Device, env backend, workers and checkpoints."""

    def __post_init__(self) -> None:
        if not isinstance(self.method, str):
            raise ConfigError(f"method must be a method name, got {shown(self.method)}")
        settings_type = method_class(self.method).Settings
        if not isinstance(self.method_settings, settings_type):  # a new method: its preset's values
            object.__setattr__(self, "method_settings", method_class(self.method).settings_for(self.preset))

    def validate(self) -> TrainConfig:
        """Raise ConfigError naming the first bad value; return self for chaining."""
        if self.preset not in PRESETS:
            raise ConfigError(f"preset {self.preset!r} unknown: use one of {', '.join(PRESETS)}")
        if method_class(self.method).needs_reference and not self.reference:
            raise ConfigError(f"method {self.method!r} needs a reference dataset: pass --reference ref.npz")
        if not 0 <= self.seed < 2**32:  # numpy's global seed range
            raise ConfigError(f"seed must be in [0, 2**32), got {shown(self.seed)}")
        for part in (self.ppo, self.policy, self.eval, self.run, self.method_settings):
            part.validate()
        return self

    @property
    def batch_size(self) -> int:
        """Samples per rollout."""
        return self.ppo.num_envs * self.ppo.num_steps

    @property
    def workers(self) -> int:
        """Env worker processes actually used (all cores by default, at most one per env)."""
        wanted = self.run.num_workers if self.run.num_workers > 0 else (os.cpu_count() or 1)
        return max(1, min(wanted, self.ppo.num_envs))

    def leaves(self) -> dict[str, Leaf]:
        """{dotted key: Leaf} of every settable value (the method's under its name)."""
        return {leaf.path: leaf for leaf in leaves(self)}

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict for YAML / JSON (the method's settings under its name)."""
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        """Inverse of ``to_dict`` (also reads the flat config of earlier versions); unknown keys are an
        error (typos must not pass silently)."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"a config must be a mapping of TrainConfig keys, got {type(data).__name__}")
        preset = data.get("preset", "paper")
        values = {k: v for k, v in flatten(data).items() if k != "preset"}
        return config_from_values(preset if isinstance(preset, str) else "paper", values, quiet=True)


def _paper() -> TrainConfig:
    return TrainConfig(preset="paper")


def _small(preset: str, num_iterations: int, eval_every: int, **run: Any) -> TrainConfig:
    return TrainConfig(
        preset=preset,
        ppo=PPOConfig(num_envs=4, num_steps=256, num_iterations=num_iterations),
        policy=PolicyConfig(hidden_sizes=(256, 128)),
        eval=EvalConfig(every=eval_every),
        run=RunConfig(checkpoint_every=5, **run),
    )


PRESETS: Mapping[str, TrainConfig] = {
    "paper": _paper(),
    # cpu: the measured table of docs/evaluation.md. Chosen to fit <= 30 min per run on 2 cores with
    # one env worker per run while two runs share them (apr and pianomime side by side): ~15-25 s per
    # iteration that way, so 60 iterations of 4 envs x 256 steps = 61k env steps (0.25 % of the
    # paper's 24.6 M), networks scaled to 256-128; evaluated every 5 iterations for the curves.
    "cpu": _small("cpu", num_iterations=60, eval_every=5, num_workers=1),
    # `make demo`: two runs (apr, pianomime) plus evaluation in ~15 min on 2 cores.
    "demo": _small("demo", num_iterations=40, eval_every=10),
    # gpu: the paper's samples (2000 iterations x 12 288 env steps = 24.6 M) from 1024 worlds x 12
    # steps instead of 24 x 512, for the warp backend on CUDA: a batched GPU world is fast only when
    # it is wide (docs/training.md, "Choosing N"). GAE bootstraps from V after 12 steps instead of
    # 512; everything else is the paper's. Speed not yet measured (scripts/gpu_check.sh).
    "gpu": TrainConfig(
        preset="gpu",
        ppo=PPOConfig(num_envs=1024, num_steps=12),
        run=RunConfig(env_backend="warp", device="cuda"),
    ),
    # smoke: a CI run in seconds.
    "smoke": TrainConfig(
        preset="smoke",
        ppo=PPOConfig(
            num_envs=2, num_steps=32, num_iterations=3, update_epochs=2, num_minibatches=2, learning_rate=1e-3
        ),  # fmt: skip
        policy=PolicyConfig(hidden_sizes=(64, 64)),
        eval=EvalConfig(every=3, max_steps=64),
        run=RunConfig(checkpoint_every=1),
    ),
}
"""The presets, as configs (a method's settings for each come from the method's own ``presets``)."""


# ---- keys of the flat config before the tree (config.yaml of older runs, --set in old scripts) ---------
RENAMED = {
    "eval_every": "eval.every",
    "eval_episodes": "eval.episodes",
    "eval_max_steps": "eval.max_steps",
    "residual_scale": "env.residual_scale",
}
"""Flat keys whose leaf name changed; every other old key is the last name of one leaf outside
``env`` (``num_envs`` -> ``ppo.num_envs``). The env's own keys always take their ``env.`` prefix."""


def resolve_key(key: str, cfg: TrainConfig, by_path: Mapping[str, Leaf] | None = None) -> str | None:
    """The dotted key of ``key`` in ``cfg``'s tree: itself, a renamed flat key, or the one leaf
    outside ``env`` with that last name (``num_envs`` -> ``ppo.num_envs``). None: the setting of
    another method (a flat config held every method's settings), to be skipped. ConfigError when
    unknown or ambiguous. ``by_path``: ``cfg.leaves()``, when the caller has it already."""
    by_path = cfg.leaves() if by_path is None else by_path
    if key in by_path:
        return key
    if key in RENAMED:
        return RENAMED[key]
    matches = [p for p in by_path if p.rsplit(".", 1)[-1] == key and not p.startswith("env.")]
    if len(matches) == 1:
        return matches[0]
    if len(matches) > 1:
        raise ConfigError(f"config key {key!r} is ambiguous: write one of {', '.join(matches)}")
    head = key.partition(".")[0]
    if head in method_names() and head != cfg.method:
        raise ConfigError(f"{key} is a setting of method {head!r}; this run's method is {cfg.method!r}")
    for other in method_names():
        if key in {f.name for f in dataclasses.fields(method_class(other).Settings)}:
            return None
    raise ConfigError(unknown_key_message(key, by_path))


def expand_legacy(values: Mapping[str, Any]) -> dict[str, Any]:
    """``env_overrides: {a: 1, physics: {b: 2}}`` -> ``env.a``, ``env.physics.b`` (the old untyped route
    into EnvConfig); other keys as they are."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        if key == "env_overrides" or key.startswith("env_overrides."):
            sub = key.partition(".")[2]
            if isinstance(value, Text):  # --set env_overrides={lookahead: 5}
                try:
                    value = yaml.safe_load(value) or {}
                except yaml.YAMLError as exc:
                    raise ConfigError(f"env_overrides: the value is not YAML ({exc})") from exc
            if isinstance(value, Mapping):
                out |= {f"env.{k}": v for k, v in flatten(value, f"{sub}." if sub else "").items()}
            elif sub:
                out[f"env.{sub}"] = value
            else:
                raise ConfigError(f"env_overrides must be a mapping of EnvConfig keys, got {shown(value)}")
        else:
            out[key] = value
    return out


def config_from_values(
    preset: str, values: Mapping[str, Any], quiet: bool = False, base: TrainConfig | None = None
) -> TrainConfig:
    """``base`` (default: the preset's config) with ``values`` ({key: value}, keys dotted, flat or
    old) set, typed and validated; the method is set first so its settings are the ones typed.
    Old keys print a note naming the new key unless ``quiet``."""
    if base is None:
        if preset not in PRESETS:
            raise ConfigError(f"preset {preset!r} unknown: use one of {', '.join(PRESETS)}")
        base = PRESETS[preset]
    if not quiet and any(k.partition(".")[0] == "env_overrides" for k in values):
        print("note: config key 'env_overrides' is now the env's own keys, e.g. 'env.lookahead' "
              "(the old key still works)", flush=True)  # fmt: skip
    values = expand_legacy(values)
    method = values.get("method")
    cfg = base
    if method is not None and method != base.method:
        if not isinstance(method, str):
            raise ConfigError(f"method must be a method name, got {shown(method)}")
        cfg = dataclasses.replace(base, method=method, method_settings=None)
    typed: dict[str, Any] = {}
    by_path = cfg.leaves()
    for key, value in values.items():
        if key == "method":
            continue
        path = resolve_key(key, cfg, by_path)
        if path is None:
            continue
        if path != key and not quiet and not key.startswith("env."):
            print(f"note: config key {key!r} is now {path!r} (the old key still works)", flush=True)
        typed[path] = value
    return replace_paths(cfg, typed).validate()


def make_config(preset: str = "paper", **values: Any) -> TrainConfig:
    """The preset's config with ``values`` set (None values ignored). Keys are TrainConfig keys,
    dotted (``**{"ppo.num_envs": 8}``) or a leaf's unique last name (``num_envs=8``)."""
    return config_from_values(preset, {k: v for k, v in values.items() if v is not None}, quiet=True)


def save_config(cfg: TrainConfig, run_dir: str | Path) -> Path:
    """Write ``run_dir/config.yaml`` (atomically) and return its path."""
    text = yaml.safe_dump(cfg.to_dict(), sort_keys=False)
    return atomic_write(Path(run_dir) / CONFIG_FILE, lambda tmp: tmp.write_text(text))


def read_config_file(path: str | Path, what: str = "--config") -> dict[str, Any]:
    """The mapping a YAML config file holds (a run's config.yaml works), as data."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{what} {path} not found: give a YAML file of TrainConfig keys")
    try:
        data = yaml.safe_load(path.read_text()) or {}  # safe_load: a tag that builds objects is an error
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{what} {path} is not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{what} {path} must hold a mapping of TrainConfig keys, got {type(data).__name__}")
    return data


def load_config(run_dir: str | Path, imports: Iterable[str] = ()) -> TrainConfig:
    """Read ``run_dir/config.yaml`` back into a validated TrainConfig (the flat files of earlier
    versions too). ``imports``: modules to import first, for a method registered by the user."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise ConfigError(
            f"no {CONFIG_FILE} in {run_dir}: is it a run folder written by apr_learning.rl.train?"
        )
    data = read_config_file(path, what="run config")
    for spec in imports:
        import_methods(spec)
    method = data.get("method")
    if isinstance(method, str) and method not in method_names():
        recorded = data.get("imports") or []
        hint = f" --import {' --import '.join(map(str, recorded))}" if recorded else " --import MODULE"
        try:
            method_class(method)  # an installed entry point, if any
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}; pass{hint} to register it") from None
    try:
        return TrainConfig.from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def recorded_batch_size(data: Mapping[str, Any]) -> int:
    """Samples per rollout of a recorded config (a run's ``config.yaml`` or a policy's metadata),
    read as data, old flat or new nested; 0 when it does not say."""
    ppo = data.get("ppo") if isinstance(data.get("ppo"), Mapping) else data
    try:
        return max(0, int(ppo.get("num_envs", 0)) * int(ppo.get("num_steps", 0)))
    except (TypeError, ValueError):
        return 0
