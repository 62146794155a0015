"""The action mapping (paper Eq. residual_action): the residual δa on top of the IK prior.

a_{1:46} = clip(a^IK + g ⊙ δa_{1:46}) within the actuators' control ranges, g = α·(ctrl range) in
the default ``ctrl_range`` mode (PianoMime's ``piano_with_shadow_hands_res.py`` +
``CanonicalSpecWrapper``: δa first clipped to [-1, 1], the pedal command (δa_47 + 1)/2) or α in
``absolute`` mode (the pedal command δa_47). One definition for one env (numpy, ``PianoEnv``) and a
batch (torch, ``WarpPianoEnv``): written with slicing and ``.clip`` only, which both have.
"""

from __future__ import annotations

from typing import Any

from apr_hand.spec import NUM_HAND_ACTUATORS


def residual_to_control(
    out: Any, a_ik: Any, residual: Any, gain: Any, ctrl_lo: Any, ctrl_hi: Any, mode: str
) -> Any:
    """Write the 47 actuator commands of ``residual`` (..., 47) on ``a_ik`` (..., 46) into ``out``
    (..., 47) and return it. ``gain`` (46,) is ``SceneLayout.residual_gain``; ``mode`` is
    ``EnvConfig.residual_mode``."""
    if mode == "ctrl_range":
        residual = residual.clip(-1.0, 1.0)
        out[..., NUM_HAND_ACTUATORS] = 0.5 * (residual[..., NUM_HAND_ACTUATORS] + 1.0)
    else:
        out[..., NUM_HAND_ACTUATORS] = residual[..., NUM_HAND_ACTUATORS]
    out[..., :NUM_HAND_ACTUATORS] = a_ik + gain * residual[..., :NUM_HAND_ACTUATORS]
    out[...] = out.clip(ctrl_lo, ctrl_hi)
    return out
