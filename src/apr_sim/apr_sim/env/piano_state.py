"""The piano's state from its joints, and the observation frame built from it: one definition for
one env (numpy, ``PianoEnv``) and a batch (torch, ``WarpPianoEnv``), written with slicing,
arithmetic and ``.clip`` only, which both have.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from apr_sim.world.scene import SUSTAIN_TRAVEL


def key_states(angles: Any, key_max_angles: Any, key_on_angle: Any) -> tuple[Any, Any]:
    """(depression in [0, 1], active) of the 88 keys from their hinge angles (..., 88): RoboPianist's
    state and ``scene.key_activations``' rule (active from ``SceneLayout.key_on_angle``)."""
    return (angles / key_max_angles).clip(0.0, 1.0), angles >= key_on_angle


def sustain_state(angle: Any) -> Any:
    """The pedal's depression in [0, 1] from its joint (a float, or a batch)."""
    if getattr(angle, "ndim", 0) == 0:  # one env: a float, numpy's scalar or a 0-d array
        return min(max(float(angle) / SUSTAIN_TRAVEL, 0.0), 1.0)
    return (angle / SUSTAIN_TRAVEL).clip(0.0, 1.0)


def write_frame(
    out: Any, slices: Mapping[str, slice], q_arm: Any, key_state: Any, sustain: Any, goal_window: Any,
    fingers: Any, a_ik: Any, demo_window: Any,
) -> Any:  # fmt: skip
    """One observation frame (``env.observation``'s components, at ``SceneLayout.obs_slices``) into
    ``out`` (frame_dim,) or (N, frame_dim): arm joints, key states, pedal, g_{t:t+H}, the fingers
    with a key, a^IK and the fingertip plan's window. Values are cast to ``out``'s dtype."""
    out[..., slices["q_hand"]] = q_arm
    out[..., slices["s_piano"]] = key_state
    out[..., slices["s_sustain"]] = sustain[..., None] if getattr(sustain, "ndim", 0) else sustain
    out[..., slices["goal"]] = goal_window
    out[..., slices["fingers"]] = fingers
    out[..., slices["a_ik"]] = a_ik
    out[..., slices["demo"]] = demo_window
    return out
