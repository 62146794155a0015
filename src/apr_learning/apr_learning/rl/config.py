"""Typed training configuration (paper defaults), presets, and YAML save/load into a run folder."""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from apr_hand.atomic_file import atomic_write
from apr_sim.vec.vec_backends import ENV_BACKENDS

METHODS = ("apr", "pianomime", "task")
PRESETS = ("smoke", "demo", "cpu", "paper", "gpu")
CONFIG_FILE = "config.yaml"


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of range."""


@dataclass
class TrainConfig:
    """Every knob of one training run. Paper values are marked (paper); the rest are our choices.

    Values the paper leaves open carry a one-line reason. The config is saved as ``config.yaml`` in
    the run folder and reloaded by ``--resume``.
    """

    # --- run ---------------------------------------------------------------------------------------
    song: str = "stan"
    """Song name or MIDI path, resolved by ``apr_sim.world.songs.load_song``."""
    songs_dir: str | None = None
    """Extra folder of songs for ``load_song`` (None: built-in pieces only)."""
    method: str = "apr"
    """``apr`` (r^G + APR style reward), ``pianomime`` (r^G + fingertip tracking) or ``task`` (r^G)."""
    reference: str | None = None
    """Reference transition dataset (npz) for APR; required when method is ``apr``."""
    seed: int = 1
    """Seeds torch, numpy, python and the envs; CPU runs are reproducible for a seed."""
    device: str = "auto"
    """``cpu``, ``cuda`` or ``auto`` (CUDA when present)."""
    env_backend: str = "shm"
    """Where the envs run: ``shm`` (processes on this machine, shared-memory arrays), ``ray`` (Ray
    actors on any node of the cluster; same observations and rewards for a seed) or ``warp`` (all
    envs batched on ``device`` with MuJoCo Warp, ``apr_sim.batched.warp_env``; the rollout then
    stays on that device)."""
    preset: str = "paper"
    """Name of the preset these values came from (recorded for the run folder)."""

    # --- environment / rollout (paper: 24 envs x 512 steps, 2000 iterations) ------------------------
    num_envs: int = 24
    """Parallel environments (paper)."""
    num_steps: int = 512
    """Control steps per env per rollout (paper)."""
    num_iterations: int = 2000
    """Rollout -> APR update -> PPO update iterations (paper)."""
    num_workers: int = 0
    """Env worker processes; 0 means os.cpu_count() (all cores), capped at num_envs."""
    rollout_groups: int = 2
    """Env row groups of the pipelined rollout (``collect.py``): the policy samples one group's
    actions while the workers step the other. 1 is CleanRL's synchronous loop; the transitions are
    the same either way (only the order of the action noise draws differs)."""
    residual_scale: float = 0.03
    """α of Eq. residual_action: a = a_IK + α·δa (paper). Passed to the env config."""

    # --- actor-critic (paper: FC 1024-256) ----------------------------------------------------------
    hidden_sizes: tuple[int, ...] = (1024, 256)
    """Hidden widths of the actor and of the critic MLP (separate trunks) (paper)."""
    init_log_std: float = -1.5
    """Initial log σ of the Gaussian residual δa: σ≈0.22. With the residual scaled by α·(each
    actuator's ctrl range) (``apr_sim.env.config.EnvConfig.residual_mode``), α·σ is 0.66 % of a range:
    ≈2 mm on the 0.3 m forearm depth slide, ≈0.01 rad on a finger flexion actuator. Chosen (in the
    earlier world, with absolute residuals) because σ≈0.6 let exploration alone drop the rollout F1
    far below the prior's; not re-tuned since."""
    normalize_obs: bool = True
    """Running mean/std observation normalisation (frozen into the exported policy)."""
    clip_action: float = 1.0
    """Residuals are clipped to ±clip_action before the env (the Gaussian is unbounded)."""

    # --- PPO (paper: clip 0.2, lr 3e-4 x 0.999 per iteration, GAE) ----------------------------------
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

    # --- hybrid reward (Eq. total_reward) -----------------------------------------------------------
    w_task: float = 1.0
    """w_G, the task reward weight; r^G is ~[0, 1.5] per step so 1 keeps it the main driver."""
    w_style: float = 0.5
    """w_S, the style weight; half of w_G so style regularises without overriding key accuracy."""
    w_track: float = 1.0
    """PianoMime baseline: weight of the fingertip tracking reward, summed into the task reward with
    weight 1 (PianoMime ``single_task/wrappers/deep_mimic.py``). Tracks the raw demonstration xy."""
    track_margin: float = 0.05
    """PianoMime baseline: gaussian tolerance margin (m) on fingertip xy distance (0.1 at margin;
    PianoMime: tol(‖Δxy‖, (0, 0.01), 0.05))."""
    track_bound: float = 0.01
    """PianoMime baseline: distance (m) under which tracking reward is 1 (about half a key width)."""
    track_use_z: bool = False
    """PianoMime baseline: also track fingertip z (PianoMime tracks xy from 2D video by default)."""

    # --- APR discriminator --------------------------------------------------------------------------
    disc_hidden_sizes: tuple[int, ...] = (1024, 256)
    """D: R^82 -> FC 1024 -> ReLU -> FC 256 -> ReLU -> FC 1 (paper)."""
    disc_learning_rate: float = 1e-4
    """Adam lr of D; lower than the policy's, as in AMP, so D does not outrun the policy."""
    disc_updates: int = 10
    """Minibatch steps of D per rollout ("updated once per rollout from minibatches")."""
    disc_batch_size: int = 512
    """Expert and replay samples per D minibatch (each)."""
    style_lambda: float = 0.25
    """λ of Eq. style_reward: r = max(0, 1 - λ(D-1)²); 0.25 makes D=-1 (policy-like) give 0 (AMP)."""
    w_gp: float = 5.0
    """w_gp of Eq. grad_penalty; 5 keeps D smooth near expert data (AMP uses 5-10)."""
    replay_size: int = 100_000
    """Policy transitions (per hand, pooled) kept for D; ~4 paper rollouts so D sees recent history."""
    disc_holdout_fraction: float = 0.1
    """Share of the reference transitions kept out of D's training, to report D on unseen reference
    data (``apr_diag/*``, asked for by the evidence issue). Not the paper's: it trains D on all 746;
    0 does the same here (the diagnostics are then skipped). Its effect on the table is unmeasured."""
    disc_input_norm: str = "none"
    """``none`` (Φ is already bounded to [0,1]/[-1,1] by Eq. feature_vector) or ``expert`` (z-score
    with the expert set's fixed mean/std)."""

    # --- logging / evaluation / checkpoints ---------------------------------------------------------
    eval_every: int = 50
    """Run a deterministic evaluation episode every N iterations (and at the end)."""
    eval_episodes: int = 1
    """Deterministic evaluation episodes each time (the env is deterministic: 1 is enough)."""
    eval_max_steps: int = 0
    """Cap on the control steps of an evaluation episode; 0 plays the whole song."""
    checkpoint_every: int = 25
    """Write ``checkpoints/latest.pt`` every N iterations (and the best-F1 one on each eval)."""
    keep_checkpoints: int = 2
    """Numbered checkpoints kept besides latest/best (older ones are deleted)."""
    env_overrides: dict[str, Any] = field(default_factory=dict)
    """Extra ``apr_sim.env.piano_env.EnvConfig`` fields (e.g. lookahead), applied as-is."""

    def validate(self) -> TrainConfig:
        """Raise ConfigError naming the first bad value; return self for chaining."""
        if self.method not in METHODS:
            raise ConfigError(f"method {self.method!r} unknown: use one of {', '.join(METHODS)}")
        if self.method == "apr" and not self.reference:
            raise ConfigError("method 'apr' needs a reference dataset: pass --reference ref.npz")
        for name in ("num_envs", "num_steps", "num_iterations", "update_epochs", "num_minibatches"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if (self.num_envs * self.num_steps) % self.num_minibatches:
            raise ConfigError(
                f"num_envs*num_steps ({self.num_envs * self.num_steps}) must be divisible by "
                f"num_minibatches ({self.num_minibatches})"
            )
        if not 0.0 < self.gamma <= 1.0 or not 0.0 <= self.gae_lambda <= 1.0:
            raise ConfigError(f"need 0<gamma<=1 and 0<=gae_lambda<=1, got {self.gamma}, {self.gae_lambda}")
        if self.style_lambda <= 0 or self.w_gp < 0 or self.replay_size < 1:
            raise ConfigError("style_lambda must be > 0, w_gp >= 0 and replay_size >= 1")
        if not 0.0 <= self.disc_holdout_fraction < 1.0:
            raise ConfigError(f"disc_holdout_fraction must be in [0, 1), got {self.disc_holdout_fraction}")
        if self.disc_input_norm not in ("none", "expert"):
            raise ConfigError(f"disc_input_norm {self.disc_input_norm!r} unknown: use 'none' or 'expert'")
        if self.env_backend not in ENV_BACKENDS:
            known = ", ".join(ENV_BACKENDS)
            raise ConfigError(f"env_backend {self.env_backend!r} unknown: use one of {known}")
        if self.rollout_groups < 1:
            raise ConfigError(f"rollout_groups must be >= 1, got {self.rollout_groups}")
        if not 0 <= self.seed < 2**32:  # numpy's global seed range
            raise ConfigError(f"seed must be in [0, 2**32), got {_shown(self.seed)}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ConfigError(f"device {self.device!r} unknown: use auto, cpu or cuda")
        return self

    def ppo_settings(self) -> dict[str, Any]:
        """The keyword arguments of ``ppo.ppo_update`` this config sets."""
        names = ("num_minibatches", "clip_coef", "vf_coef", "ent_coef", "max_grad_norm", "norm_adv",
                 "clip_vloss", "target_kl")  # fmt: skip
        return {"epochs": self.update_epochs, **{k: getattr(self, k) for k in names}}

    def apr_settings(self) -> dict[str, Any]:
        """The keyword arguments of ``apr.apr_update`` this config sets."""
        return {"updates": self.disc_updates, "batch_size": self.disc_batch_size, "w_gp": self.w_gp}

    def aux_weight(self) -> float:
        """The weight of r_aux in the hybrid reward: w_S (APR), w_track (PianoMime), 0 (task)."""
        return {"apr": self.w_style, "pianomime": self.w_track, "task": 0.0}[self.method]

    def env_config(self):
        """The run's ``apr_sim.env.config.EnvConfig``: α = residual_scale, then env_overrides (nested
        sub-configs as dicts, e.g. ``{"physics": {"distal_coupling": True}}``)."""
        from apr_sim.env.config import env_config_from_dict  # noqa: PLC0415 - the env's layer, on demand

        try:
            return env_config_from_dict({"residual_scale": self.residual_scale, **self.env_overrides})
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"bad env_overrides {self.env_overrides}: {exc}") from exc

    def env_config_dict(self) -> dict[str, Any]:
        """The run's EnvConfig as the plain dict its checkpoints and exported policies carry."""
        from apr_sim.env.config import env_config_to_dict  # noqa: PLC0415

        return env_config_to_dict(self.env_config())

    @property
    def batch_size(self) -> int:
        """Samples per rollout."""
        return self.num_envs * self.num_steps

    @property
    def workers(self) -> int:
        """Env worker processes actually used (all cores by default, at most one per env)."""
        wanted = self.num_workers if self.num_workers > 0 else (os.cpu_count() or 1)
        return max(1, min(wanted, self.num_envs))

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (tuples as lists) for YAML/JSON."""
        out = dataclasses.asdict(self)
        for k, v in out.items():
            if isinstance(v, tuple):
                out[k] = list(v)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Inverse of to_dict; unknown keys are an error (typos must not pass silently)."""
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ConfigError(f"unknown config keys {unknown}; valid keys: {sorted(names)}")
        return cls(**{k: coerce(k, v) for k, v in data.items()})  # a config.yaml from elsewhere: typed


@functools.cache
def _defaults() -> TrainConfig:
    return TrainConfig()


def _shown(value: Any, limit: int = 120) -> str:
    """``repr(value)`` cut to ``limit`` characters (an int of 5000 digits has no repr at all)."""
    try:
        text = repr(value) if not isinstance(value, BaseException) else str(value)
    except ValueError:
        text = f"<{type(value).__name__} too large to show>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _whole(value: Any) -> int:
    """``value`` as an int if it is a whole number (not a bool); TypeError / ValueError else."""
    if isinstance(value, bool) or not float(value).is_integer():
        raise TypeError(repr(value))
    return int(float(value)) if isinstance(value, float) else int(value)


def coerce(key: str, value: Any) -> Any:
    """``value`` as the type of field ``key`` (ConfigError naming the key and the expected type)."""
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    if key not in names:
        raise ConfigError(f"unknown config key {key!r}; valid keys: {', '.join(sorted(names))}")
    default = getattr(_defaults(), key)
    try:
        if value is None:
            if default is not None and key not in ("target_kl", "reference", "songs_dir"):
                raise TypeError("None")
            return None
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise TypeError(type(value).__name__)
            return value
        if isinstance(default, int):
            return _whole(value)
        if isinstance(default, float) or key == "target_kl":
            if isinstance(value, bool) or not math.isfinite(float(value)):
                raise TypeError(repr(value))
            return float(value)
        if isinstance(default, tuple):
            items = value if isinstance(value, list | tuple) else [value]
            sizes = tuple(_whole(x) for x in items)
            if not sizes or min(sizes) < 1:
                raise ValueError("layer sizes must be integers >= 1")
            return sizes
        if isinstance(default, dict):
            if not isinstance(value, dict):
                raise TypeError(type(value).__name__)
            return value
        if isinstance(value, dict | list | tuple | bytes):
            raise TypeError(type(value).__name__)
        return str(value)
    except (TypeError, ValueError, OverflowError) as exc:
        want = "a mapping" if isinstance(default, dict) else type(default).__name__
        raise ConfigError(
            f"config key {key} wants {want} (default {default!r}), got {_shown(value)} ({_shown(exc)})"
        ) from exc


# Preset overrides on top of the paper defaults. smoke: a CI run in seconds; cpu: ~1 h on 2 cores.
PRESET_OVERRIDES: dict[str, dict[str, Any]] = {
    "paper": {},
    # cpu: the measured table of docs/evaluation.md. Chosen to fit <= 30 min per run on 2 cores with
    # one env worker per run while two runs share them (apr and pianomime side by side): measured
    # ~15-25 s per iteration that way (rollout 7-10 s, PPO 4-10 s), so 60 iterations of 4 envs x 256
    # steps = 61k env steps (0.25 % of the paper's 24.6 M), networks scaled to 256-128; evaluated
    # every 5 iterations for the learning curves.
    "cpu": {
        "num_envs": 4,
        "num_steps": 256,
        "num_iterations": 60,
        "num_workers": 1,
        "hidden_sizes": (256, 128),
        "disc_hidden_sizes": (256, 128),
        "disc_batch_size": 256,
        "replay_size": 20_000,
        "eval_every": 5,
        "checkpoint_every": 5,
    },
    # `make demo`: two runs (apr, pianomime) plus evaluation in ~15 min on 2 cores.
    "demo": {
        "num_envs": 4,
        "num_steps": 256,
        "num_iterations": 40,
        "hidden_sizes": (256, 128),
        "disc_hidden_sizes": (256, 128),
        "disc_batch_size": 256,
        "replay_size": 10_000,
        "eval_every": 10,
        "checkpoint_every": 5,
    },
    # gpu: the paper's samples (2000 iterations x 12 288 env steps = 24.6 M) from 1024 worlds x 12
    # steps instead of 24 x 512, for ``--env-backend warp --device cuda``: a batched GPU world is
    # fast only when it is wide (docs/training.md, "Choosing N"). The rollout is shorter than the
    # paper's, so GAE bootstraps from V after 12 steps instead of 512; everything else is the
    # paper's. Its speed has not been measured yet (scripts/gpu_check.sh).
    "gpu": {
        "num_envs": 1024,
        "num_steps": 12,
        "env_backend": "warp",
        "device": "cuda",
    },
    "smoke": {
        "num_envs": 2,
        "num_steps": 32,
        "num_iterations": 3,
        "hidden_sizes": (64, 64),
        "disc_hidden_sizes": (64, 32),
        "update_epochs": 2,
        "num_minibatches": 2,
        "disc_updates": 2,
        "disc_batch_size": 64,
        "replay_size": 1_000,
        "eval_every": 3,
        "eval_max_steps": 64,
        "checkpoint_every": 1,
        "learning_rate": 1e-3,
    },
}


def make_config(preset: str = "paper", **overrides: Any) -> TrainConfig:
    """Paper defaults, then the preset's overrides, then explicit overrides (None values ignored)."""
    if preset not in PRESET_OVERRIDES:
        raise ConfigError(f"preset {preset!r} unknown: use one of {', '.join(PRESETS)}")
    values = {**PRESET_OVERRIDES[preset], **{k: v for k, v in overrides.items() if v is not None}}
    values["preset"] = preset
    try:
        return TrainConfig(**values).validate()
    except TypeError as exc:
        raise ConfigError(f"bad config override: {exc}") from exc


def save_config(cfg: TrainConfig, run_dir: str | Path) -> Path:
    """Write ``run_dir/config.yaml`` (atomically) and return its path."""
    text = yaml.safe_dump(cfg.to_dict(), sort_keys=False)
    return atomic_write(Path(run_dir) / CONFIG_FILE, lambda tmp: tmp.write_text(text))


def load_config(run_dir: str | Path) -> TrainConfig:
    """Read ``run_dir/config.yaml`` back into a validated TrainConfig."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise ConfigError(
            f"no {CONFIG_FILE} in {run_dir}: is it a run folder written by apr_learning.rl.train?"
        )
    try:
        with open(path) as fh:
            data = yaml.safe_load(fh) or {}  # safe_load: a tag that constructs objects is an error
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path} is not valid YAML ({exc}): restore the run's config.yaml") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path} holds a {type(data).__name__}, not a mapping of TrainConfig fields")
    return TrainConfig.from_dict(data).validate()
