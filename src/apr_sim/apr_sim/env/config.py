"""EnvConfig: every setting of the piano environment in one typed dataclass."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from apr_hand.constants import CONTROL_DT

from apr_sim.world.env_model import PhysicsConfig
from apr_sim.world.ik import IKConfig
from apr_sim.world.trajectories import TrajectoryConfig

IK_LOOPS = ("closed", "open", "cached")
RESIDUAL_MODES = ("ctrl_range", "absolute")


@dataclass(frozen=True)
class EnvConfig:
    """Settings of ``PianoEnv``. Defaults are the paper's (20 Hz, H = 10, 4 frames, α = 0.03) and,
    where it is silent, PianoMime's code, which it adopts (facts with source paths in
    ``shared/notes/pianomime-robopianist-facts.md``); every other value is an opt-in option."""

    control_dt: float = CONTROL_DT
    """Control period (s); the physics runs 0.005 s steps, 10 per control step."""
    lookahead: int = 10
    """H: goal and demonstrator windows cover steps t … t + H."""
    frame_stack: int = 4
    """Observation frames stacked (oldest first)."""
    residual_scale: float = 0.03
    """α of the residual action (paper Eq. residual_action; PianoMime's ``residual_factor``)."""
    residual_mode: str = "ctrl_range"
    """``ctrl_range`` (PianoMime ``piano_with_shadow_hands_res.py`` + ``CanonicalSpecWrapper``): δa is
    clipped to [-1, 1], actuator i moves by α·δa_i·(ctrl_max_i - ctrl_min_i) and the pedal command is
    (δa_47 + 1)/2; ``absolute``: α·δa in actuator units and the pedal command δa_47 (clipped)."""
    ik_loop: str = "closed"
    """``closed``: a^IK solved every step from the simulator's joint positions (PianoMime
    ``ResidualWrapper._get_prior_action``); ``open``: solved every step from the IK's own previous
    solution, never reading the sim; ``cached``: the open-loop prior computed once per song."""
    ik_lead_steps: int = 1
    """The IK prior aims at the targets this many steps ahead (compensates the servos' lag)."""
    init_qpos_noise: float = 0.0
    """Std (rad / m) of Gaussian noise on the initial hand joints, drawn from reset's seed."""
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    """Model options: distal J1 = J2 coupling (off), gravity compensation (on), forearm servos."""
    ik: IKConfig = field(default_factory=IKConfig)
    """IK prior weights and solver (PianoMime's QP; ``IKConfig.relaxed()`` is the ablation)."""
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    """Fingertip plan heights."""

    def __post_init__(self) -> None:
        if self.ik_loop not in IK_LOOPS:
            raise ValueError(f"EnvConfig.ik_loop {self.ik_loop!r} unknown: use one of {', '.join(IK_LOOPS)}")
        if self.residual_mode not in RESIDUAL_MODES:
            raise ValueError(
                f"EnvConfig.residual_mode {self.residual_mode!r} unknown: "
                f"use one of {', '.join(RESIDUAL_MODES)}"
            )


def env_config_to_dict(config: EnvConfig) -> dict:
    """EnvConfig → plain nested dict (tuples as lists), for YAML/JSON metadata."""

    def plain(v):
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        return v

    return plain(dataclasses.asdict(config))


def env_config_from_dict(data: dict | None) -> EnvConfig:
    """Inverse of ``env_config_to_dict``; missing keys keep their defaults, unknown keys raise."""
    data = dict(data or {})
    nested = {"physics": PhysicsConfig, "ik": IKConfig, "trajectory": TrajectoryConfig}
    for key, cls in nested.items():
        if isinstance(data.get(key), dict):
            names = {f.name: f for f in dataclasses.fields(cls)}
            unknown = sorted(set(data[key]) - set(names))
            if unknown:
                raise ValueError(f"unknown EnvConfig.{key} keys {unknown}; valid: {sorted(names)}")
            data[key] = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data[key].items()})
    names = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"unknown EnvConfig keys {unknown}; valid: {sorted(names)}")
    return EnvConfig(**data)
