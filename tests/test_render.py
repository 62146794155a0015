"""Tests for apr_sim.media.render: offscreen frames, key tints, H.264 mp4 with the expected frame count."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from apr_hand.model import build_hands_spec
from apr_sim.media import render
from apr_sim.media.render import GOAL_RGBA, HIT_RGBA, WRONG_RGBA, RenderConfig, RenderError

SMALL = RenderConfig(width=160, height=120, lookat=(0.3, 0.0, 0.1), distance=0.8)


@pytest.fixture(scope="module")
def hands():
    model = build_hands_spec().compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def _fake_keys(model: mujoco.MjModel) -> list[np.ndarray]:
    """Two "keys" made of hand parts: the right forearm's and the left forearm's geoms (big, visible)."""
    jids = [model.joint("rh_forearm_tx").id, model.joint("lh_forearm_tx").id]
    groups = render.key_geom_groups(model, jids)
    # The mount body carries no geom: take the geoms of the child body (the forearm).
    out = []
    for jid in jids:
        body = model.jnt_bodyid[jid]
        child = [b for b in range(model.nbody) if model.body_parentid[b] == body]
        out.append(np.flatnonzero(np.isin(model.geom_bodyid, child)))
    assert all(len(g) == 0 for g in groups) and all(len(g) > 0 for g in out)
    return out


def test_key_tints_truth_table():
    goal = np.array([1, 1, 0, 0], bool)
    pressed = np.array([0, 1, 1, 0], bool)
    assert render.key_tints(goal, pressed) == [(0, GOAL_RGBA), (1, HIT_RGBA), (2, WRONG_RGBA)]
    with pytest.raises(ValueError, match="same shape"):
        render.key_tints(goal, pressed[:3])


def test_odd_size_is_rejected(hands):
    with pytest.raises(RenderError, match="even"):
        render.make_renderer(hands[0], 161, 120)


def test_tint_colours_the_key_and_restores_the_model(hands):
    model, data = hands
    keys = _fake_keys(model)
    fr = render.FrameRenderer(model, SMALL, keys)
    rgba_before = model.geom_rgba.copy()
    plain = fr.render(data).astype(int)
    goal = fr.render(data, goal_keys=np.array([True, False])).astype(int)
    wrong = fr.render(data, pressed_keys=np.array([False, True])).astype(int)
    fr.close()
    np.testing.assert_array_equal(model.geom_rgba, rgba_before)
    assert plain.shape == (120, 160, 3) and plain.max() > 40  # something lit is in view
    changed_goal = np.any(goal != plain, axis=-1)
    changed_wrong = np.any(wrong != plain, axis=-1)
    assert changed_goal.sum() > 200 and changed_wrong.sum() > 200
    # Blue tint on the right hand's forearm (image right half), red on the left one (left half).
    g, w = goal[changed_goal], wrong[changed_wrong]
    assert g[:, 2].mean() > g[:, 0].mean() + 20
    assert w[:, 0].mean() > w[:, 2].mean() + 20
    assert np.flatnonzero(changed_goal.any(0)).mean() > 80 > np.flatnonzero(changed_wrong.any(0)).mean()


def test_video_recorder_writes_expected_frame_count(hands, tmp_path):
    model, _ = hands
    data = mujoco.MjData(model)
    rec = render.VideoRecorder(tmp_path / "sub" / "v.mp4", model, SMALL, _fake_keys(model))
    n = 25
    for i in range(n):
        data.ctrl[:] = 0.3 * np.sin(0.2 * i)
        for _ in range(10):
            mujoco.mj_step(model, data)
        rec.add(data, goal_keys=np.array([i % 2 == 0, False]), pressed_keys=np.array([False, i > 10]))
    path = rec.close()
    assert path.is_file() and rec.num_frames == n
    assert render.video_frame_count(path) == n
    frames = render.read_video_frames(path)
    assert frames.shape == (n, 120, 160, 3)
    # The hands move and the tint blinks: consecutive frames differ.
    assert np.abs(frames[1:].astype(int) - frames[:-1].astype(int)).mean(axis=(1, 2, 3)).min() > 0.05


def test_video_recorder_keeps_silent_video_when_audio_unavailable(hands, tmp_path, monkeypatch):
    model, data = hands
    monkeypatch.setenv("PATH", str(tmp_path))  # no fluidsynth on PATH
    rec = render.VideoRecorder(tmp_path / "a.mp4", model, SMALL, audio=True)
    act = np.zeros(88, bool)
    act[40] = True
    for _ in range(6):
        rec.add(data, pressed_keys=act)
    path = rec.close()
    assert rec.audio_error is not None and "fluidsynth" in rec.audio_error
    assert render.video_frame_count(path) == 6


def test_probe_gl_backend_finds_the_configured_backend():
    assert render.choose_gl_backend() in render.GL_BACKENDS


def test_scene_goal_keys_are_tinted():
    """On the real piano scene the goal key's pixels turn blue and its neighbours keep their colour."""
    from apr_sim.world.scene import scene_index, scene_model

    model = scene_model()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    idx = scene_index(model)
    cfg = RenderConfig(width=320, height=240, camera="top")
    fr = render.FrameRenderer(model, cfg, render.key_geom_groups(model, idx.key_joint_ids))
    goal = np.zeros(88, bool)
    goal[39] = True  # middle C, a white key
    plain = fr.render(data).astype(int)
    tinted = fr.render(data, goal_keys=goal).astype(int)
    fr.close()
    changed = np.any(tinted != plain, axis=-1)
    assert changed.sum() > 20
    px = tinted[changed]
    assert px[:, 2].mean() > px[:, 0].mean() + 60  # blue
    cols = np.flatnonzero(changed.any(axis=0))
    assert cols.max() - cols.min() < 320 / 88 * 4  # one key wide (the keyboard spans the image)


def test_record_rollout_video_of_the_env(tmp_path):
    from apr_sim.env.piano_env import PianoEnv

    env = PianoEnv("c_major_scale")
    path = render.record_rollout_video(env, None, tmp_path / "roll.mp4", max_steps=8, config=SMALL)
    assert render.video_frame_count(path) == 9  # the reset frame + one per step
