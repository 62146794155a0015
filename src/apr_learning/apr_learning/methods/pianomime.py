"""PianoMime's baseline: r^G plus per-frame fingertip tracking of the human demonstration.

PianoMime (``single_task/wrappers/deep_mimic.py``) adds, with weight 1, the mean over the fingers
of tol(‖Δxy‖, (0, 0.01), 0.05) between each robot fingertip and the demonstrator's at the same
frame; the env reports both in its step info (``fingertips``, ``demo_fingertips``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch

from apr_learning.methods.base import Method
from apr_learning.rl.baselines import fingertip_tracking_reward
from apr_learning.rl.config_tree import ConfigError
from apr_learning.rl.storage import RolloutStorage


@dataclass(frozen=True)
class TrackingSettings:
    """PianoMime's tracking reward."""

    w_track: float = 1.0
    """Weight of the fingertip tracking reward, summed into the task reward with weight 1 (PianoMime
    ``single_task/wrappers/deep_mimic.py``). Tracks the raw demonstration xy."""
    track_margin: float = 0.05
    """Gaussian tolerance margin (m) on fingertip xy distance (0.1 at margin; PianoMime:
    tol(‖Δxy‖, (0, 0.01), 0.05))."""
    track_bound: float = 0.01
    """Distance (m) under which tracking reward is 1 (about half a key width)."""
    track_use_z: bool = False
    """Also track fingertip z (PianoMime tracks xy from 2D video by default)."""

    def validate(self) -> None:
        if self.track_margin <= 0 or self.track_bound < 0:
            raise ConfigError(
                f"pianomime.track_margin must be > 0 and track_bound >= 0, got {self.track_margin}, "
                f"{self.track_bound}"
            )


class FingertipTracking(Method):
    """r_aux = r^track, weighted by ``w_track``."""

    name = "pianomime"
    label = "PianoMime"
    Settings = TrackingSettings
    role = "baseline"
    step_keys = ("fingertips", "demo_fingertips")

    def aux_weight(self) -> float:
        return self.settings.w_track

    def step_reward(self, step: Mapping[str, torch.Tensor]) -> torch.Tensor:
        s = self.settings
        return fingertip_tracking_reward(
            step["fingertips"], step["demo_fingertips"], s.track_bound, s.track_margin, s.track_use_z
        )

    def iteration_scalars(self, storage: RolloutStorage, stats: Mapping[str, float]) -> dict[str, float]:
        return {"charts/reward_tracking": float(storage.r_aux.mean())}
