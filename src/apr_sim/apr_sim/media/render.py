"""Offscreen MuJoCo rendering of a piano performance (goal keys highlighted) to an H.264 mp4."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
from apr_hand.constants import CONTROL_DT

# EGL (Mesa llvmpipe here) is the default headless backend; must be chosen before mujoco is imported.
os.environ.setdefault("MUJOCO_GL", "egl")

import imageio_ffmpeg  # noqa: E402
import mujoco  # noqa: E402

GL_BACKENDS: Final[tuple[str, ...]] = ("egl", "osmesa")
VIDEO_FPS: Final[float] = 1.0 / CONTROL_DT  # a frame per control step: the video plays in real time

# Key tints (RGBA): a goal key not pressed yet, a goal key pressed, a pressed key that is no goal.
GOAL_RGBA: Final[tuple[float, ...]] = (0.2, 0.55, 1.0, 1.0)
HIT_RGBA: Final[tuple[float, ...]] = (0.1, 0.85, 0.2, 1.0)
WRONG_RGBA: Final[tuple[float, ...]] = (0.95, 0.15, 0.1, 1.0)


class RenderError(RuntimeError):
    """Offscreen rendering is unavailable or was misused (the message says how to fix it)."""


@dataclass(frozen=True)
class RenderConfig:
    """Image size and the free camera looking at the keyboard and hands."""

    camera: str | None = "player"
    """Named model camera to film from (the scene's "player" view); None or absent: the free camera."""
    width: int = 640
    """Image width in pixels (even, for yuv420p)."""
    height: int = 480
    """Image height in pixels (even, for yuv420p)."""
    lookat: tuple[float, float, float] | None = (0.1, 0.0, 0.05)
    """World point the camera aims at; None: the model's centre (``model.stat.center``)."""
    distance: float | None = 1.1
    """Camera distance (m); None: 1.2 x the model's extent."""
    azimuth: float = 180.0
    """Degrees; 180 looks along −x, i.e. from the player's seat (+x) toward the keyboard."""
    elevation: float = -50.0
    """Degrees below the horizon."""
    fps: float = VIDEO_FPS
    """Frames per second of the written video."""
    quality: int = 6
    """imageio-ffmpeg quality 0..10 (10 = best, largest)."""


def probe_gl_backend(backend: str, timeout: float = 30.0) -> bool:
    """True when MuJoCo can open a tiny offscreen context with ``backend`` (tested in a subprocess)."""
    code = (
        'import mujoco; m = mujoco.MjModel.from_xml_string(\'<mujoco><worldbody><geom size=".1"/>'
        "</worldbody></mujoco>'); r = mujoco.Renderer(m, 16, 16); r.update_scene(mujoco.MjData(m)); "
        "r.render(); r.close()"
    )
    env = {**os.environ, "MUJOCO_GL": backend}
    env.pop("PYOPENGL_PLATFORM", None)
    try:
        res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return False
    return res.returncode == 0


def choose_gl_backend() -> str:
    """Pick a working offscreen backend (EGL, then OSMesa) for processes that render later.

    Only effective before ``mujoco`` is imported by a *new* process (MuJoCo reads MUJOCO_GL once):
    call it in a CLI before spawning workers, or set ``MUJOCO_GL`` yourself.
    """
    preferred = os.environ.get("MUJOCO_GL", "egl")
    for backend in (preferred, *[b for b in GL_BACKENDS if b != preferred]):
        if probe_gl_backend(backend):
            os.environ["MUJOCO_GL"] = backend
            return backend
    raise RenderError(
        "no offscreen OpenGL backend works (tried EGL and OSMesa): install Mesa's EGL "
        "(libegl1, libgl1-mesa-dri) or `apt-get install libosmesa6` and set MUJOCO_GL=osmesa"
    )


def make_renderer(model: mujoco.MjModel, width: int = 640, height: int = 480) -> mujoco.Renderer:
    """A ``mujoco.Renderer`` with shadows and reflections off (3-5x faster on a CPU rasteriser)."""
    if width % 2 or height % 2:
        raise RenderError(f"width and height must be even for H.264/yuv420p, got {width}x{height}")
    # The offscreen framebuffer must hold the image: grow it in the model's visual settings.
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    try:
        renderer = mujoco.Renderer(model, height=height, width=width)
    except Exception as exc:  # the GL layer raises assorted types (ImportError, GLError, RuntimeError)
        backend = os.environ.get("MUJOCO_GL", "")
        raise RenderError(
            f"cannot open an offscreen OpenGL context with MUJOCO_GL={backend!r} ({exc}); "
            "try MUJOCO_GL=osmesa (needs `apt-get install libosmesa6`) or MUJOCO_GL=egl"
        ) from exc
    if model.nlight == 0:
        # Without scene lights only the dim default headlight shines: the dark hand meshes vanish.
        model.vis.headlight.ambient[:] = np.maximum(model.vis.headlight.ambient, 0.35)
        model.vis.headlight.diffuse[:] = np.maximum(model.vis.headlight.diffuse, 0.65)
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
    return renderer


def make_camera(model: mujoco.MjModel, config: RenderConfig) -> mujoco.MjvCamera:
    """``config.camera`` when the model has it, else the free camera of ``config``."""
    cam = mujoco.MjvCamera()
    if config.camera is not None and mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, config.camera) >= 0:
        cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        cam.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, config.camera)
        return cam
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = model.stat.center if config.lookat is None else config.lookat
    cam.distance = 1.2 * model.stat.extent if config.distance is None else config.distance
    cam.azimuth = config.azimuth
    cam.elevation = config.elevation
    return cam


def key_geom_groups(model: mujoco.MjModel, key_joint_ids: Sequence[int]) -> list[np.ndarray]:
    """Per key, the geom ids of the body its hinge joint moves (the geoms to tint)."""
    groups = []
    for jid in key_joint_ids:
        body = model.jnt_bodyid[int(jid)]
        groups.append(np.flatnonzero(model.geom_bodyid == body))
    return groups


def key_tints(goal: np.ndarray, pressed: np.ndarray) -> list[tuple[int, tuple[float, ...]]]:
    """(key, rgba) for every key to tint: goal not pressed, goal pressed, or pressed but no goal."""
    goal = np.asarray(goal, dtype=bool)
    pressed = np.asarray(pressed, dtype=bool)
    if goal.shape != pressed.shape:
        raise ValueError(f"goal {goal.shape} and pressed {pressed.shape} must have the same shape")
    tints = []
    for k in np.flatnonzero(goal | pressed):
        if goal[k]:
            tints.append((int(k), HIT_RGBA if pressed[k] else GOAL_RGBA))
        else:
            tints.append((int(k), WRONG_RGBA))
    return tints


class FrameRenderer:
    """Renders RGB frames of one model, tinting the geoms of goal / pressed keys for that frame only."""

    def __init__(
        self,
        model: mujoco.MjModel,
        config: RenderConfig = RenderConfig(),
        key_geoms: list[np.ndarray] | None = None,
    ) -> None:
        self.model = model
        self.config = config
        self.key_geoms = key_geoms or []
        self.renderer = make_renderer(model, config.width, config.height)
        self.camera = make_camera(model, config)

    def render(
        self, data: mujoco.MjData, goal_keys: np.ndarray | None = None, pressed_keys: np.ndarray | None = None
    ) -> np.ndarray:
        """One (height, width, 3) uint8 frame of ``data``; key tints need ``key_geoms`` at init."""
        saved: list[tuple[np.ndarray, np.ndarray]] = []
        if self.key_geoms and (goal_keys is not None or pressed_keys is not None):
            n = len(self.key_geoms)
            goal = np.zeros(n, bool) if goal_keys is None else np.asarray(goal_keys, bool)[:n]
            pressed = np.zeros(n, bool) if pressed_keys is None else np.asarray(pressed_keys, bool)[:n]
            for key, rgba in key_tints(goal, pressed):
                ids = self.key_geoms[key]
                saved.append((ids, self.model.geom_rgba[ids].copy()))
                self.model.geom_rgba[ids] = rgba
        try:
            self.renderer.update_scene(data, camera=self.camera)
        finally:
            # The tint lives in the model: restore it at once so physics/other renderers never see it.
            for ids, rgba in saved:
                self.model.geom_rgba[ids] = rgba
        return self.renderer.render()

    def close(self) -> None:
        """Release the GL context."""
        self.renderer.close()


class VideoWriter:
    """Streams RGB frames into an H.264 mp4 (imageio-ffmpeg's static ffmpeg)."""

    def __init__(self, path: str | Path, width: int, height: int, fps: float = VIDEO_FPS, quality: int = 6):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.size = (width, height)
        self.num_frames = 0
        self._gen = imageio_ffmpeg.write_frames(
            str(self.path), self.size, fps=fps, codec="libx264", quality=quality, macro_block_size=2
        )
        self._gen.send(None)  # start ffmpeg

    def add(self, frame: np.ndarray) -> None:
        """Append one (height, width, 3) uint8 frame."""
        if frame.shape != (self.size[1], self.size[0], 3) or frame.dtype != np.uint8:
            raise ValueError(
                f"frame must be uint8 {(self.size[1], self.size[0], 3)}, got {frame.dtype} {frame.shape}"
            )
        self._gen.send(np.ascontiguousarray(frame))
        self.num_frames += 1

    def close(self) -> Path:
        """Finish the file (flushes ffmpeg) and return its path."""
        if self._gen is not None:
            self._gen.close()
            self._gen = None
        return self.path


class VideoRecorder:
    """Render-and-encode one performance: ``add(data, goal, pressed)`` per control step, then ``close``.

    With ``audio=True`` the key activations passed to ``add`` are synthesised (``apr_sim.media.audio``)
    and muxed into the mp4 at close; if fluidsynth or the soundfont is missing the silent video is
    kept and ``audio_error`` says why.
    """

    def __init__(
        self,
        path: str | Path,
        model: mujoco.MjModel,
        config: RenderConfig = RenderConfig(),
        key_geoms: list[np.ndarray] | None = None,
        audio: bool = False,
        control_dt: float | None = None,
    ) -> None:
        self.path = Path(path)
        self.config = config
        self.audio = audio
        self.control_dt = 1.0 / config.fps if control_dt is None else control_dt
        self.frames = FrameRenderer(model, config, key_geoms)
        self.writer = VideoWriter(self.path, config.width, config.height, config.fps, config.quality)
        self.activations: list[np.ndarray] = []
        self.sustain: list[bool] = []
        self.audio_error: str | None = None
        self.render_seconds = 0.0

    @property
    def num_frames(self) -> int:
        """Frames written so far."""
        return self.writer.num_frames

    def add(
        self,
        data: mujoco.MjData,
        goal_keys: np.ndarray | None = None,
        pressed_keys: np.ndarray | None = None,
        sustain: bool = False,
    ) -> None:
        """Render ``data`` (tinting goal/pressed keys) and append it; remember presses for audio."""
        t0 = time.perf_counter()
        self.writer.add(self.frames.render(data, goal_keys, pressed_keys))
        self.render_seconds += time.perf_counter() - t0
        if pressed_keys is not None:
            self.activations.append(np.asarray(pressed_keys, dtype=bool).copy())
            self.sustain.append(bool(sustain))

    def add_step(self, data: mujoco.MjData, info: dict) -> None:
        """``add`` with the goal, pressed keys and sustain taken from a PianoEnv ``info`` dict."""
        self.add(
            data, info.get("goal_keys"), info.get("key_activation"), bool(info.get("sustain_activation", 0))
        )

    def close(self) -> Path:
        """Finish the mp4 (with audio when asked and available) and return its path."""
        self.writer.close()
        self.frames.close()
        if self.audio:
            from apr_sim.media.audio import AudioError, add_audio_to_video

            if not self.activations:
                self.audio_error = "no key activations were recorded (pass pressed_keys to add())"
            else:
                try:
                    add_audio_to_video(
                        self.path, np.stack(self.activations), self.control_dt, sustain=np.array(self.sustain)
                    )
                except AudioError as exc:
                    self.audio_error = str(exc)
            if self.audio_error:
                print(
                    f"[apr_sim.media.render] video written without audio: {self.audio_error}", file=sys.stderr
                )
        return self.path


def video_frame_count(path: str | Path) -> int:
    """Number of frames in a video file (decodes it with ffmpeg)."""
    frames, _secs = imageio_ffmpeg.count_frames_and_secs(str(path))
    return int(frames)


def read_video_frames(path: str | Path) -> np.ndarray:
    """All frames of a video as (T, H, W, 3) uint8 (for tests and inspection)."""
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = reader.__next__()
    w, h = meta["size"]
    frames = [np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 3) for buf in reader]
    return np.stack(frames) if frames else np.zeros((0, h, w, 3), np.uint8)


def env_scene_handles(env: Any) -> tuple[mujoco.MjModel, mujoco.MjData, list[np.ndarray] | None]:
    """(model, data, key geom groups) of a ``PianoEnv`` (key tints need its scene index)."""
    model = getattr(env, "model", None)
    data = getattr(env, "data", None)
    if model is None or data is None:
        raise RenderError(f"{type(env).__name__} exposes no .model/.data to render")
    key_geoms = None
    index = getattr(env, "index", None) or getattr(env, "scene_index", None)
    key_joints = getattr(index, "key_joint_ids", None) if index is not None else None
    if key_joints is not None:
        key_geoms = key_geom_groups(model, key_joints)
    return model, data, key_geoms


def record_rollout_video(
    env: Any,
    policy_fn: Callable[[np.ndarray], np.ndarray] | None,
    out_path: str | Path,
    max_steps: int | None = None,
    audio: bool = False,
    config: RenderConfig = RenderConfig(),
    seed: int | None = 0,
) -> Path:
    """Roll out ``policy_fn`` (obs → residual[47]; None = the IK prior alone) in ``env`` and film it.

    One frame per control step, starting with the reset state; goal keys are tinted blue, hit goal
    keys green, wrong presses red. ``audio=True`` muxes synthesised piano sound into the mp4.
    """
    from apr_sim.env.episode import play

    model, data, key_geoms = env_scene_handles(env)
    control_dt = float(getattr(getattr(env, "config", None), "control_dt", 1.0 / VIDEO_FPS))
    recorder = VideoRecorder(out_path, model, config, key_geoms, audio=audio, control_dt=control_dt)

    def film(info: dict) -> None:
        recorder.add_step(data, info)

    try:
        play(env, policy_fn, seed=seed, max_steps=max_steps, on_reset=film, on_step=film)
    finally:
        path = recorder.close()
    return path


if __name__ == "__main__":
    if sys.argv[1:] == ["--choose-backend"]:
        try:
            print(choose_gl_backend())
        except RenderError as exc:
            sys.exit(f"apr_sim.media.render: {exc}")
    else:
        sys.exit("usage: python -m apr_sim.media.render --choose-backend")
