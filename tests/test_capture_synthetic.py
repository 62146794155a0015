"""Synthetic capture: deterministic, in the bridge's wire format, human-like kinematics."""

from __future__ import annotations

import numpy as np
import pytest
from apr_capture.hand_kinematics import DIP_PIP_RATIO, HandPose, hand_joints_local, pose_in_world
from apr_capture.synthetic_capture import generate, write_capture
from apr_capture.wire import parse_frame
from apr_hand.openxr import FINGERTIPS, JOINT_INDEX, LONG_FINGER_CHAINS, NUM_JOINTS, PALM, WRIST


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Paper eq. (finger retargeting): unsigned angle between consecutive bone vectors."""
    cos = np.sum(a * b, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.arccos(np.clip(cos, -1, 1))


@pytest.fixture(scope="module")
def clean() -> np.ndarray:
    """Noise-free 8 s capture parsed by the bridge's parser: (T, 2, 26, 3) REP-103 positions."""
    frames = [parse_frame(line) for line in generate(seed=3, duration_s=8.0, noise_m=0.0)]
    assert all(len(f.hands) == 2 and all(h.valid.all() for h in f.hands) for f in frames)
    return np.array([[h.positions for h in f.hands] for f in frames])


def test_deterministic_and_seeded(tmp_path):
    a = list(generate(seed=1, duration_s=1.0))
    assert a == list(generate(seed=1, duration_s=1.0))
    assert a != list(generate(seed=2, duration_s=1.0))
    path = write_capture(tmp_path / "c.jsonl", seed=1, duration_s=1.0)
    lines = path.read_text().splitlines()
    assert lines[0].startswith("# SYNTHETIC") and lines[1:] == a


def test_default_clip_shape():
    frames = [parse_frame(line) for line in generate()]
    t = np.array([f.t for f in frames])
    # tol[any-x86]: wire timestamps rounded to µs; 1e-5 s ≫ that
    assert len(frames) == 600 and np.allclose(np.diff(t), 1 / 30, atol=1e-5)  # ~20 s at 30 Hz
    assert all([h.handedness for h in f.hands] == [0, 1] for f in frames)
    assert all(f.source == "openxr" and f.frame_id == "quest_local_floor" for f in frames)


def test_dip_follows_two_thirds_of_pip(clean):
    for chain in LONG_FINGER_CHAINS.values():
        b = [clean[:, :, chain[i + 1]] - clean[:, :, chain[i]] for i in range(4)]
        pip, dip = _angle(b[1], b[2]), _angle(b[2], b[3])
        # tol[any-x86]: wire quantisation: 10 µm position rounding over ~2 cm bones ≲ 1e-3 rad
        np.testing.assert_allclose(dip, DIP_PIP_RATIO * pip, atol=3e-3)  # 10 um wire rounding
        assert np.degrees(pip).min() > 15  # arched fingers, never flat
        assert np.degrees(pip).std() > 2  # and they move (key presses)


def test_rigid_bones_and_palm(clean):
    for chain in LONG_FINGER_CHAINS.values():
        for i in range(4):
            length = np.linalg.norm(clean[:, :, chain[i + 1]] - clean[:, :, chain[i]], axis=-1)
            # tol[any-x86]: wire quantisation (5 decimals = 10 µm), not round-off
            assert np.ptp(length) < 1e-4  # 5-decimal rounding only
    mc, px = JOINT_INDEX["middle_metacarpal"], JOINT_INDEX["middle_proximal"]
    # tol[any-x86]: wire quantisation: half of two 5-decimal positions, ≤ 1e-5
    np.testing.assert_allclose(clean[:, :, PALM], 0.5 * (clean[:, :, mc] + clean[:, :, px]), atol=2e-5)


def test_hands_over_keyboard_and_moving(clean):
    wrist = clean[:, :, WRIST]
    assert (wrist[:, 0, 1] > wrist[:, 1, 1]).all()  # left hand on the left (REP-103 +y)
    tips = clean[:, :, list(FINGERTIPS)]
    assert (tips[..., 2] < wrist[:, :, None, 2]).all()  # fingertips below the wrist: on the keys
    assert np.ptp(wrist[:, :, 1], axis=0).min() > 0.02  # the hands drift along the keyboard
    thumb_tip = clean[:, :, JOINT_INDEX["thumb_tip"]]
    assert np.ptp(thumb_tip - wrist, axis=0).max() > 0.005  # the thumb moves relative to the wrist


def test_flexion_moves_tips_toward_palm():
    rest = HandPose(np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4))
    bent = HandPose(np.full(4, 0.8), np.full(4, 0.8), np.zeros(4), np.zeros(4))
    p0, r0 = hand_joints_local(rest)
    p1, _ = hand_joints_local(bent)
    tip = JOINT_INDEX["index_tip"]
    assert p1[tip, 1] < p0[tip, 1] - 0.03  # toward -n (palmar)
    for r in r0:  # joint frames are rotations
        # tol[any-x86]: float64 rotations: round-off ~1e-15 ≪ 1e-9
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-9)
    _, quat = pose_in_world(rest, "left", np.zeros(3), 0.1, 0.2, 0.0)
    # tol[any-x86]: float64 unit quaternions: round-off ~1e-15 ≪ 1e-9
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), np.ones(NUM_JOINTS), atol=1e-9)
