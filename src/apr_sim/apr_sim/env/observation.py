"""Observation layout (paper Table I): the one place that defines order and sizes, and the stack.

One frame = the concatenation, in this order, of

====================  ====  =====================================================================
q_hand                  54  joint positions, left then right, ``apr_hand.spec.ARM_JOINTS`` order
s_piano                 88  key depression in [0, 1] (key 0 = A0)
s_sustain                1  sustain pedal state in [0, 1]
goal                   979  g_{t:t+H}: (H + 1) × 89 rows of the goal roll (88 keys + sustain)
fingers                 10  f_t: finger should press now, left thumb..little then right
a_ik                    46  a^IK_t, the IK prior's actuator targets (action order)
demo                   396  d_{t:t+H}: (H + 1) × 12 × xyz (``ik.TARGET_SITES`` order)
====================  ====  =====================================================================

1574 numbers; the observation stacks ``frame_stack`` = 4 frames, oldest first (6296).
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np
from apr_hand.spec import NUM_ARM_JOINTS, NUM_HAND_ACTUATORS

from apr_sim.world.piano_geometry import NUM_KEYS

LOOKAHEAD: Final[int] = 10
ROLL_WIDTH: Final[int] = NUM_KEYS + 1
COMPONENTS: Final[tuple[tuple[str, int], ...]] = (
    ("q_hand", 2 * NUM_ARM_JOINTS),
    ("s_piano", NUM_KEYS),
    ("s_sustain", 1),
    ("goal", (LOOKAHEAD + 1) * ROLL_WIDTH),
    ("fingers", 10),
    ("a_ik", NUM_HAND_ACTUATORS),
    ("demo", (LOOKAHEAD + 1) * 36),
)
FRAME_DIM: Final[int] = sum(n for _, n in COMPONENTS)  # 1574
FRAME_STACK: Final[int] = 4
OBS_DIM: Final[int] = FRAME_STACK * FRAME_DIM  # 6296


def _slices() -> dict[str, slice]:
    out, start = {}, 0
    for name, n in COMPONENTS:
        out[name] = slice(start, start + n)
        start += n
    return out


SLICES: Final[dict[str, slice]] = _slices()


def component_dims(lookahead: int) -> tuple[tuple[str, int], ...]:
    """Component sizes for another lookahead H (goal and demo scale with H + 1)."""
    dims = dict(COMPONENTS)
    dims["goal"] = (lookahead + 1) * ROLL_WIDTH
    dims["demo"] = (lookahead + 1) * 36
    return tuple((name, dims[name]) for name, _ in COMPONENTS)


def copy_of(x: Any) -> Any:
    """A copy of a numpy array or a torch tensor (``.clone()``; numpy arrays have none)."""
    return x.clone() if hasattr(x, "clone") else x.copy()


class FrameStack:
    """The stacked observation, oldest frame first, written in place: one env's (numpy, the
    default buffer) or a batch's (``buffer`` (N, num_frames · frame_dim), e.g. a torch tensor on
    the Warp env's device). Slicing and assignment only, which both have."""

    def __init__(self, frame_dim: int = FRAME_DIM, num_frames: int = FRAME_STACK, buffer: Any = None):
        self.frame_dim, self.num_frames = frame_dim, num_frames
        self.obs = np.zeros(frame_dim * num_frames, dtype=np.float32) if buffer is None else buffer
        if self.obs.shape[-1] != frame_dim * num_frames:
            raise ValueError(f"buffer must end in {frame_dim * num_frames}, got {tuple(self.obs.shape)}")

    def reset(self, frame: Any, rows: Any = None) -> Any:
        """Fill every slot with ``frame`` (the first observation repeats s_0); with ``rows`` (N,)
        bool, only those rows of a batch. Returns a copy of the stacked observation."""
        stacked = self.obs.reshape(tuple(self.obs.shape[:-1]) + (self.num_frames, self.frame_dim))
        if rows is None:
            stacked[...] = frame[..., None, :]
        else:
            stacked[rows] = frame[rows][..., None, :]
        return copy_of(self.obs)

    def push(self, frame: Any) -> Any:
        """Drop the oldest frame, append ``frame``; returns a copy of the stacked observation."""
        f = self.frame_dim
        older = self.obs[..., f:]
        # numpy copies overlapping slices correctly; torch needs the source copied first
        self.obs[..., :-f] = older.clone() if hasattr(older, "clone") else older
        self.obs[..., -f:] = frame
        return copy_of(self.obs)


def unstack(obs: np.ndarray, frame_dim: int = FRAME_DIM) -> np.ndarray:
    """(…, num_frames, frame_dim) view of stacked observations."""
    obs = np.asarray(obs)
    return obs.reshape(obs.shape[:-1] + (-1, frame_dim))


def component(obs_or_frame: np.ndarray, name: str, frame: int = -1) -> np.ndarray:
    """One named component of a frame (``frame`` indexes the stack when given a stacked obs)."""
    x = np.asarray(obs_or_frame)
    if x.shape[-1] != FRAME_DIM:
        x = unstack(x)[..., frame, :]
    return x[..., SLICES[name]]
