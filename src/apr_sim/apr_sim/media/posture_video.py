"""Close-up posture pictures: one hand filmed from beside the keyboard so the finger arcs (MCP, PIP
and DIP bends) are visible, two performances side by side (e.g. PianoMime | APR), plus stills.

The frames are re-rendered from recorded scene ``qpos`` (``apr_learning.eval.rollout``'s ``qpos``), so
two policies are compared at exactly matched control steps.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import mujoco
import numpy as np

from apr_sim.media.render import VIDEO_FPS, VideoWriter, make_renderer

# Panel colours as in the paper's figures: PianoMime purple, APR orange.
LABEL_COLORS: Final[dict[str, tuple[int, int, int]]] = {
    "PianoMime": (148, 103, 189),
    "Ours (APR)": (255, 127, 14),
}


@dataclass(frozen=True)
class CloseUp:
    """A free camera that follows one hand's palm, looking across the keys from the hand's outer side."""

    side: str = "right"
    """Which hand to follow (``left`` / ``right``)."""
    distance: float = 0.32
    """Camera distance from the palm (m): the hand fills most of the frame."""
    azimuth: float | None = None
    """Degrees (MuJoCo: the camera looks along (cos az, sin az) in the horizontal plane); None: from
    the hand's outer side along the keyboard (−90 for right, 90 for left), which shows the fingers'
    flexion in profile."""
    elevation: float = -12.0
    """Degrees below the horizon (low: the key tops and the finger arcs above them)."""
    lookat_offset: tuple[float, float, float] = (-0.06, 0.0, -0.02)
    """From the palm body toward the fingertips and the keys (world frame, m)."""
    smoothing: float = 0.5
    """Exponential smoothing of the followed point per frame (0: none), so the view does not jitter."""
    width: int = 480
    height: int = 360


def _camera(model: mujoco.MjModel, view: CloseUp) -> mujoco.MjvCamera:
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance = view.distance
    cam.azimuth = view.azimuth if view.azimuth is not None else (-90.0 if view.side == "right" else 90.0)
    cam.elevation = view.elevation
    return cam


def render_closeups(model: mujoco.MjModel, qpos: np.ndarray, view: CloseUp = CloseUp()) -> np.ndarray:
    """(T, H, W, 3) uint8 close-up frames of a recorded (T, nq) scene qpos trajectory."""
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"qpos must be (T, {model.nq}) scene positions, got {qpos.shape}")
    data = mujoco.MjData(model)
    renderer = make_renderer(model, view.width, view.height)
    cam = _camera(model, view)
    palm = model.body(("rh_" if view.side == "right" else "lh_") + "palm").id
    frames = np.empty((len(qpos), view.height, view.width, 3), np.uint8)
    point = None
    try:
        for t, q in enumerate(qpos):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            target = data.xpos[palm] + np.asarray(view.lookat_offset)
            point = target if point is None else view.smoothing * point + (1 - view.smoothing) * target
            cam.lookat[:] = point
            renderer.update_scene(data, camera=cam)
            frames[t] = renderer.render()
    finally:
        renderer.close()
    return frames


def labelled(frames: np.ndarray, label: str, bar: int = 8) -> np.ndarray:
    """Frames with a coloured bar on top naming the method by colour (PianoMime purple, APR orange)."""
    out = frames.copy()
    out[:, :bar] = LABEL_COLORS.get(label, (128, 128, 128))
    return out


def side_by_side(
    model: mujoco.MjModel,
    qpos_by_label: dict[str, np.ndarray],
    out_mp4: str | Path,
    view: CloseUp = CloseUp(),
    fps: float = VIDEO_FPS,
) -> tuple[Path, dict[str, np.ndarray]]:
    """Write the panels (one per label, left to right) into one mp4, cut to the shortest rollout.
    Returns the path and each label's frames (for stills)."""
    frames = {label: labelled(render_closeups(model, q, view), label) for label, q in qpos_by_label.items()}
    n = min(len(f) for f in frames.values())
    writer = VideoWriter(out_mp4, view.width * len(frames), view.height, fps)
    try:
        for t in range(n):
            writer.add(np.concatenate([f[t] for f in frames.values()], axis=1))
    finally:
        path = writer.close()
    return path, frames


def write_stills(
    frames: dict[str, np.ndarray],
    steps: Sequence[int],
    out_dir: str | Path,
    control_dt: float,
    title: str = "",
) -> list[Path]:
    """One PNG per step: the labelled panels at that matched control step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for step in steps:
        fig, axes = plt.subplots(1, len(frames), figsize=(4.8 * len(frames), 3.9), squeeze=False)
        for ax, (label, f) in zip(axes[0], frames.items(), strict=True):
            ax.imshow(f[min(step, len(f) - 1)])
            color = np.array(LABEL_COLORS.get(label, (128, 128, 128))) / 255.0
            ax.set_title(label, color=color, fontweight="bold")
            ax.axis("off")
        fig.suptitle(f"{title}  step {step} (t = {step * control_dt:.2f} s)".strip())
        fig.tight_layout()
        path = out_dir / f"posture_step{step:04d}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(path)
    return paths


def busy_steps(key_activation: np.ndarray, count: int = 4) -> list[int]:
    """``count`` steps spread over the episode, each the busiest (most keys down) in its slice."""
    act = np.asarray(key_activation, dtype=bool).sum(axis=1)
    edges = np.linspace(0, len(act), count + 1).astype(int)
    return [int(a + np.argmax(act[a:b])) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]
