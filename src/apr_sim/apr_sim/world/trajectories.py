"""Demonstrator trajectories d_t: world xyz of 2 wrists + 10 fingertips per control step.

Row order per step (12 × 3 = 36 numbers, ``ik.TARGET_SITES``): left wrist, left thumb..little,
right wrist, right thumb..little. The observation carries the window d_{t:t+H} (11 × 36 = 396).

Sources:
* a PianoMime demonstration (``Song.demonstration``): the human fingering and fingertip xy; its z is
  not 3-D (0 pressed / 0.045 free in Stan_1), so heights always come from the key geometry;
* otherwise a plan from the notes (``fingering.plan_fingering``).

Heights: a pressing fingertip goes ``press_depth`` below the top of its key (past full travel, so
the position servo bottoms the key out); a free fingertip hovers ``hover_height`` above the white
keys, except one step before a press and after a release where it is ``approach_height`` above
the key, so that presses are short vertical strokes. Wrists follow their hand's fingertips at the
IK model's rest offset and a constant height.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

from apr_sim.world.fingering import NUM_FINGERS, StepNote, finger_offsets, plan_fingering
from apr_sim.world.piano_geometry import (
    BLACK_MASK,
    HINGE_X,
    KEY_CENTERS,
    KEY_LENGTHS,
    NUM_KEYS,
    WHITE_KEY_TOP,
)

STEP_DIM: Final[int] = 36  # 12 targets × xyz
# Fingertip x over a key: white keys 1.5 cm behind their front edge (clear of the black keys even
# when a blocked finger slides back), black keys 1.5 cm behind theirs.
_PRESS_X: Final[np.ndarray] = np.where(BLACK_MASK, HINGE_X + KEY_LENGTHS - 0.015, HINGE_X + 0.135)
# x of a free fingertip: over the white keys' front part, so a descent onto a white key is vertical
# and never lands on the black keys (the thumb sits nearer the player).
FREE_X: Final[np.ndarray] = np.array([0.075, 0.06, 0.057, 0.06, 0.065])
# Wrist relative to the mean of its hand's long fingertips (the IK rest posture's offset).
WRIST_OFFSET_X: Final[float] = 0.19
WRIST_OFFSET_Z: Final[float] = 0.055
WRIST_OFFSET_Y: Final[dict[str, float]] = {"left": 0.0, "right": 0.0}


class TrajectoryError(ValueError):
    """Malformed demonstration or fingering arrays."""


@dataclass(frozen=True)
class TrajectoryConfig:
    """Heights of the fingertip plan (m)."""

    press_depth: float = 0.026
    """How far below the key's top a pressing fingertip aims. Past the travel (8 mm at the press
    point) on purpose: the finger servos are soft (~1 N·m/rad), and the key spring needs ~1.3 N,
    so the remaining position error is what presses the key down (tuned on open-loop F1)."""
    black_press_depth: float = 0.026
    """The same for black keys (shorter lever from the hinge, narrower top)."""
    hover_height: float = 0.025
    """Free fingertips above the white key tops (black tops are 12.5 mm higher)."""
    approach_height: float = 0.012
    """Height above the key one step before a press / after a release."""
    approach_steps: int = 2
    """Steps before a press during which the free fingertip already hovers over its key."""
    max_x_offset: float = 0.02
    """How far a demonstration's fingertip x may stray from the key's press point."""


def fingertip_xy_plan(fingering: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """(T, 2, 5, 2) xy of planned fingertips: on the key when pressing, else at the hand's spread."""
    num_steps = fingering.shape[0]
    xy = np.zeros((num_steps, 2, NUM_FINGERS, 2))
    for h, side in enumerate(("left", "right")):
        xy[:, h, :, 0] = FREE_X
        xy[:, h, :, 1] = anchors[:, h, None] + finger_offsets(side)
    return _snap_to_keys(xy, fingering)


def _snap_to_keys(xy: np.ndarray, fingering: np.ndarray, max_dx: float | None = None) -> np.ndarray:
    """Put pressing fingertips over their key (y at the key centre, x at/near the press point)."""
    out = xy.copy()
    pressed = fingering >= 0
    keys = fingering[pressed]
    if max_dx is None:
        out[..., 0][pressed] = _PRESS_X[keys]
    else:
        out[..., 0][pressed] = np.clip(out[..., 0][pressed], _PRESS_X[keys] - max_dx, _PRESS_X[keys] + max_dx)
    out[..., 1][pressed] = KEY_CENTERS[keys, 1]
    return out


def approach_keys(fingering: np.ndarray, ahead: int) -> tuple[np.ndarray, np.ndarray]:
    """For each free (t, hand, finger): the key it presses within ``ahead`` steps, else the key it
    released one step ago, else −1; and how many steps away (+ ahead, −1 behind, 0 none)."""
    num_steps = fingering.shape[0]
    pressed = fingering >= 0
    key = np.full(fingering.shape, -1)
    dist = np.zeros(fingering.shape, dtype=np.int64)
    for k in range(ahead, 0, -1):  # nearest press wins: assign the farthest first
        nxt = np.full(fingering.shape, -1)
        nxt[: num_steps - k] = fingering[k:]
        hit = ~pressed & (nxt >= 0)
        key[hit], dist[hit] = nxt[hit], k
    prv = np.full(fingering.shape, -1)
    prv[1:] = fingering[:-1]
    hit = ~pressed & (key < 0) & (prv >= 0)
    key[hit], dist[hit] = prv[hit], -1
    return key, dist


def fingertip_heights(fingering: np.ndarray, config: TrajectoryConfig = TrajectoryConfig()) -> np.ndarray:
    """(T, 2, 5) fingertip z from the fingering (T, 2, 5) (key index or −1).

    Pressing: key top − press_depth; one step before a press or after a release: key top +
    approach_height; otherwise hover_height above the white keys.
    """
    pressed = fingering >= 0
    key_top = np.where(pressed, KEY_CENTERS[np.clip(fingering, 0, NUM_KEYS - 1), 2], WHITE_KEY_TOP)
    depth = np.where(
        BLACK_MASK[np.clip(fingering, 0, NUM_KEYS - 1)], config.black_press_depth, config.press_depth
    )
    z = np.where(pressed, key_top - depth, WHITE_KEY_TOP + config.hover_height)
    key, dist = approach_keys(fingering, 1)
    near = key >= 0
    z[near] = KEY_CENTERS[key[near], 2] + config.approach_height
    return z


def _approach_xy(xy: np.ndarray, fingering: np.ndarray, config: TrajectoryConfig) -> np.ndarray:
    """Free fingertips about to press (``approach_steps`` ahead) or just released hover over the key."""
    out = xy.copy()
    key, _ = approach_keys(fingering, config.approach_steps)
    near = key >= 0
    out[..., 0][near] = _PRESS_X[key[near]]
    out[..., 1][near] = KEY_CENTERS[key[near], 1]
    return out


def wrist_targets(fingertips: np.ndarray, config: TrajectoryConfig = TrajectoryConfig()) -> np.ndarray:
    """(T, 2, 3) wrist targets from fingertips (T, 2, 5, 3): behind the long fingers, constant height."""
    long_xy = fingertips[:, :, 1:, :2].mean(axis=2)
    wrists = np.empty(fingertips.shape[:2] + (3,))
    wrists[..., 0] = long_xy[..., 0] + WRIST_OFFSET_X
    wrists[..., 1] = long_xy[..., 1] + np.array([WRIST_OFFSET_Y["left"], WRIST_OFFSET_Y["right"]])
    wrists[..., 2] = WHITE_KEY_TOP + config.hover_height + WRIST_OFFSET_Z
    return wrists


def assemble(fingertips: np.ndarray, wrists: np.ndarray) -> np.ndarray:
    """(T, 12, 3) targets in TARGET_SITES order from fingertips (T, 2, 5, 3) and wrists (T, 2, 3)."""
    num_steps = fingertips.shape[0]
    out = np.empty((num_steps, 2, 1 + NUM_FINGERS, 3))
    out[:, :, 0] = wrists
    out[:, :, 1:] = fingertips
    return out.reshape(num_steps, 12, 3)


def planned_trajectory(
    notes: list[StepNote], num_steps: int, config: TrajectoryConfig = TrajectoryConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """(targets (T, 12, 3), fingering (T, 2, 5)) planned from notes on the control-step grid."""
    fingering, anchors = plan_fingering(notes, num_steps)
    xy = fingertip_xy_plan(fingering, anchors)
    return _finish(xy, fingering, config), fingering


def demonstration_trajectory(
    demo_fingertips: np.ndarray,
    demo_fingering: np.ndarray,
    num_steps: int,
    config: TrajectoryConfig = TrajectoryConfig(),
) -> tuple[np.ndarray, np.ndarray]:
    """(targets (T, 12, 3), fingering (T, 2, 5)) from a PianoMime demonstration.

    ``demo_fingertips`` (T_d, 2, 5, 3) and ``demo_fingering`` (T_d, 2, 5) at the control rate;
    cropped or padded (last frame repeated, fingers lifted) to ``num_steps``.
    """
    tips = np.asarray(demo_fingertips, dtype=np.float64)
    fing = np.asarray(demo_fingering).astype(np.int64)
    if tips.ndim != 4 or tips.shape[1:] != (2, NUM_FINGERS, 3) or fing.shape != tips.shape[:3]:
        raise TrajectoryError(
            "demonstration fingertips must be (T, 2, 5, 3) and fingering (T, 2, 5), "
            f"got {tips.shape}, {fing.shape}"
        )
    if tips.shape[0] == 0 or not np.all(np.isfinite(tips[..., :2])):
        raise TrajectoryError("demonstration fingertips are empty or not finite")
    if np.any((fing < -1) | (fing >= NUM_KEYS)):
        raise TrajectoryError("demonstration fingering must hold key indices 0..87 or -1")
    if tips.shape[0] < num_steps:
        pad = num_steps - tips.shape[0]
        tips = np.concatenate([tips, np.repeat(tips[-1:], pad, axis=0)])
        fing = np.concatenate([fing, np.full((pad, 2, NUM_FINGERS), -1, dtype=np.int64)])
    tips, fing = tips[:num_steps], fing[:num_steps]
    xy = _snap_to_keys(tips[..., :2], fing, max_dx=config.max_x_offset)
    return _finish(xy, fing, config), fing


def _finish(xy: np.ndarray, fingering: np.ndarray, config: TrajectoryConfig) -> np.ndarray:
    xy = _approach_xy(xy, fingering, config)
    tips = np.concatenate([xy, fingertip_heights(fingering, config)[..., None]], axis=-1)
    return assemble(tips, wrist_targets(tips, config))


def trajectory_window(targets: np.ndarray, t: int, horizon: int, out: np.ndarray | None = None) -> np.ndarray:
    """d_{t:t+H}: (H + 1, 12, 3) targets from step t on, the last step repeated past the end."""
    idx = np.minimum(np.arange(t, t + horizon + 1), targets.shape[0] - 1)
    if out is None:
        return targets[idx]
    np.take(targets, idx, axis=0, out=out)
    return out


def song_step_notes(song, control_dt: float) -> list[StepNote]:
    """A song's notes on the control grid, rounded like ``songs.goal_roll`` (≥ 1 step each)."""
    out = []
    for n in song.notes:
        s = round(n.start / control_dt)
        out.append(StepNote(n.key, s, max(round(n.end / control_dt), s + 1), n.hand))
    return out


def aligned_demonstration(song, control_dt: float) -> tuple[np.ndarray, np.ndarray] | None:
    """A song's demonstration (fingertips (T_d, 2, 5, 3), fingering (T_d, 2, 5)) shifted onto its
    goal roll (``demonstration_offset``), or None when it has none at the control rate."""
    demo = song.demonstration
    if demo is None or abs(demo.dt - control_dt) >= 1e-9:
        return None
    from apr_sim.world.songs import goal_roll  # noqa: PLC0415 - songs imports nothing from here

    shift = demonstration_offset(demo.fingering, goal_roll(song, control_dt)[:, :NUM_KEYS] > 0.5)
    return _shift(np.asarray(demo.fingertips, dtype=np.float64), demo.fingering, shift)


def song_trajectory(
    song, num_steps: int, control_dt: float, config: TrajectoryConfig = TrajectoryConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """(targets (T, 12, 3), fingering (T, 2, 5)) of a ``songs.Song``: its demonstration, else a plan."""
    aligned = aligned_demonstration(song, control_dt)
    if aligned is not None:
        return demonstration_trajectory(*aligned, num_steps, config)
    return planned_trajectory(song_step_notes(song, control_dt), num_steps, config)


def song_demo_fingertips(song, num_steps: int, control_dt: float, targets: np.ndarray) -> np.ndarray:
    """(T, 2, 5, 3) raw demonstration fingertips on the control grid, as PianoMime tracks them.

    The PianoMime demonstration's own xyz (aligned like ``song_trajectory``, cropped or padded with
    its last frame), not the key-snapped IK targets (PianoMime ``single_task/wrappers/deep_mimic.py``
    tracks the demonstration itself). Songs without a demonstration have only the plan: its
    fingertips (``targets`` (T, 12, 3)) are returned.
    """
    aligned = aligned_demonstration(song, control_dt)
    if aligned is None:
        return np.asarray(targets).reshape(-1, 2, 1 + NUM_FINGERS, 3)[:, :, 1:].copy()
    tips = aligned[0]
    if tips.shape[0] < num_steps:
        tips = np.concatenate([tips, np.repeat(tips[-1:], num_steps - tips.shape[0], axis=0)])
    return tips[:num_steps].copy()


def demonstration_offset(fingering: np.ndarray, goal_keys: np.ndarray, max_shift: int = 4) -> int:
    """Steps the demonstration's fingering lags the goal roll (best overlap within ±max_shift).

    PianoMime's Stan_1 fingering lags its MIDI by one 50 ms step; aligning it makes the prior press
    when the goal asks.
    """
    pressed = np.zeros((fingering.shape[0], NUM_KEYS), dtype=bool)
    t_idx, h_idx, f_idx = np.nonzero(fingering >= 0)
    pressed[t_idx, fingering[t_idx, h_idx, f_idx]] = True
    n = min(len(pressed), len(goal_keys))
    best, best_overlap = 0, -1
    for shift in sorted(range(-max_shift, max_shift + 1), key=abs):
        a = pressed[max(shift, 0) : n + min(shift, 0)]
        b = goal_keys[max(-shift, 0) : n - max(shift, 0)]
        m = min(len(a), len(b))
        overlap = int((a[:m] & b[:m]).sum())
        if overlap > best_overlap:
            best, best_overlap = shift, overlap
    return best


def _shift(tips: np.ndarray, fingering: np.ndarray, shift: int) -> tuple[np.ndarray, np.ndarray]:
    """Drop the first ``shift`` demonstration steps (or prepend −shift idle copies of the first)."""
    if shift > 0:
        return tips[shift:], fingering[shift:]
    if shift < 0:
        pad_f = np.full((-shift,) + fingering.shape[1:], -1, dtype=fingering.dtype)
        return np.concatenate([np.repeat(tips[:1], -shift, 0), tips]), np.concatenate([pad_f, fingering])
    return tips, fingering
