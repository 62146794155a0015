"""EnvConfig: every setting of the piano environment in one typed dataclass."""

from __future__ import annotations

from dataclasses import dataclass, field

from apr_sim.ik import IKConfig
from apr_sim.trajectories import TrajectoryConfig


@dataclass(frozen=True)
class EnvConfig:
    """Settings of ``PianoEnv`` (defaults follow the paper: 20 Hz, H = 10, 4 frames, α = 0.03)."""

    control_dt: float = 0.05
    """Control period (s); the physics runs 0.005 s steps, 10 per control step."""
    lookahead: int = 10
    """H: goal and demonstrator windows cover steps t … t + H."""
    frame_stack: int = 4
    """Observation frames stacked (oldest first)."""
    residual_scale: float = 0.03
    """α of the residual action a = a^IK + α·δa (paper Eq. residual_action)."""
    ik_lead_steps: int = 1
    """The IK prior aims at the targets this many steps ahead (compensates the servos' lag)."""
    cache_ik: bool = True
    """Reuse a^IK across episodes: the prior depends only on the song, not on the sim state."""
    init_qpos_noise: float = 0.0
    """Std (rad / m) of Gaussian noise on the initial hand joints, drawn from reset's seed."""
    ik: IKConfig = field(default_factory=IKConfig)
    """IK prior weights and solver."""
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    """Fingertip plan heights."""
