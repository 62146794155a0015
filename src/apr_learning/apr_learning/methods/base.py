"""What a training method adds to residual PPO: the ``Method`` interface, and its context.

The paper's loop (``apr_learning.rl.train``) is the same for every method: collect a rollout with
the residual policy, compute the hybrid reward r = w_G·r^G + w_aux·r_aux (Eq. total_reward), run
GAE and PPO. A method supplies r_aux and anything it learns on the side:

* ``needs_features``: the rollout stores each hand's Φ(s_t), Φ(s_t+1) (Eq. feature_vector);
* ``step_keys`` + ``step_reward``: an auxiliary reward computed per control step from the env's
  step info (PianoMime's fingertip tracking); the same torch code runs on host and device rollouts;
* ``update``: its own learning step after each rollout, which may fill ``storage.r_aux`` from the
  whole rollout (APR's discriminator update and style rewards);
* ``iteration_scalars`` / ``evaluation_scalars``: its TensorBoard scalars;
* ``state_dict`` / ``load_state_dict``: what checkpoints carry so ``--resume`` continues it.

A method's own settings are a frozen dataclass (``Settings``); the trainer's config holds the
running method's settings under the method's name (``--set apr.w_style=0.5``). ``presets`` gives
other values for the trainer's presets (``smoke``, ``cpu``, ...); missing presets use the defaults.
"""

from __future__ import annotations

from abc import ABC
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import torch

from apr_learning.rl.storage import RolloutStorage


@dataclass(frozen=True)
class NoSettings:
    """A method without settings of its own."""

    def validate(self) -> None:
        """Raise ``ConfigError`` naming a bad value (none here)."""


@dataclass
class MethodContext:
    """What a method is built with: the run's whole config, the device of the networks, and the
    generator every minibatch draw of the run uses (checkpointed by the trainer)."""

    config: Any  # apr_learning.rl.config.TrainConfig (not imported: the config imports the methods)
    device: torch.device
    generator: torch.Generator


class Method(ABC):  # noqa: B024 - every hook has a default: a method overrides what it adds
    """One training method: the defaults are the task-only baseline (r_aux = 0, nothing learned)."""

    name: ClassVar[str]
    """Registry key, ``--method`` value and run-folder name (``runs/SONG/NAME/seedS``)."""
    label: ClassVar[str]
    """Its name in tables, plots and reports."""
    Settings: ClassVar[type] = NoSettings
    """Its own settings: a frozen dataclass with defaults (and a ``validate()``)."""
    presets: ClassVar[Mapping[str, Any]] = {}
    """Preset name -> Settings instance for that preset."""
    role: ClassVar[str | None] = None
    """``ours`` / ``baseline``: the pair the tables' Δ % column compares (None: neither)."""
    needs_features: ClassVar[bool] = False
    """Store Φ(s_t), Φ(s_t+1) of both hands in the rollout (``storage.phi`` / ``phi_next``)."""
    needs_reference: ClassVar[bool] = False
    """The run must name a reference transition dataset (``--reference``)."""
    step_keys: ClassVar[tuple[str, ...]] = ()
    """Env step-info keys ``step_reward`` reads; empty: no per-step auxiliary reward."""

    def __init__(self, settings: Any, context: MethodContext) -> None:
        self.settings = settings
        self.context = context

    @classmethod
    def settings_for(cls, preset: str) -> Any:
        """This method's settings under ``preset`` (its defaults where it names none)."""
        return cls.presets.get(preset, cls.Settings())

    def aux_weight(self) -> float:
        """w_aux, the weight of r_aux in the hybrid reward (Eq. total_reward's w_S for APR)."""
        return 0.0

    def step_reward(self, step: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """r_aux of one control step, (N,) float32, from the ``step_keys`` of the env's step info
        (tensors on the rollout's device). Called only when ``step_keys`` is not empty."""
        raise NotImplementedError(f"{type(self).__name__} names step_keys but has no step_reward")

    def update(self, storage: RolloutStorage) -> dict[str, float]:
        """The method's own step after a rollout; may write ``storage.r_aux``. Returns its stats."""
        return {}

    def iteration_scalars(self, storage: RolloutStorage, stats: Mapping[str, float]) -> dict[str, float]:
        """TensorBoard scalars of an iteration, given ``update``'s stats (``charts/`` or ``losses/``)."""
        return {}

    def evaluation_scalars(self, logger: Any, global_step: int) -> dict[str, float]:
        """Extra scalars at each evaluation (``logger``: ``rl.tb.Logger``, for text summaries)."""
        return {}

    def state_dict(self) -> dict[str, Any]:
        """What a checkpoint keeps of the method (tensors and plain data only)."""
        return {}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:  # noqa: B027 - nothing to restore
        """Inverse of ``state_dict``."""
