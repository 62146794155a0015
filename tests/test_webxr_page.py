"""The bridge's WebXR page in headless Chromium, driven by its scripted XRSession stand-in
(?fake_xr=1), streams hand frames over the WebSocket and the bridge publishes them correctly."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time

import numpy as np
from apr_capture.hand_joints import JOINT_INDEX, PALM
from capture_helpers import read_dump, start_bridge, subscriber_cmd, wait_for_line, wait_subscribed, ws_url
from conftest import skip_unless_ci
from websockets.sync.client import connect

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FRAMES = 40


def _expected(side: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """REP-103 poses of the page's stand-in hand (see web/hands.js) at frame k."""
    s = -1.0 if side == 0 else 1.0
    j = np.arange(25)
    xr = np.stack([0.15 * s + 0.002 * j, 0.9 + 0.001 * k + 0 * j, -0.35 - 0.006 * j], axis=1)
    pos = np.stack([-xr[:, 2], -xr[:, 0], xr[:, 1]], axis=1)  # x=-z, y=-x, z=y
    quat = np.stack([0 * j, -np.sin(0.025 * j), 0 * j, np.cos(0.025 * j)], axis=1)  # +X_xr is -y_ros
    mc, px = JOINT_INDEX["middle_metacarpal"] - 1, JOINT_INDEX["middle_proximal"] - 1
    pos = np.vstack([0.5 * (pos[mc] + pos[px]), pos])
    quat = np.vstack([quat[mc], quat])
    return pos, quat


def test_webxr_page_streams_through_bridge(spawn, tmp_path):
    if not os.path.exists(CHROMIUM):
        skip_unless_ci("Debian chromium not installed (apt-get install chromium)")
    # A high max_rate: the page paces itself to it, and timer jitter must not make it skip frames.
    bridge, port, _, token = start_bridge(spawn, "max_rate:=1000.0")
    dump = tmp_path / "got.jsonl"
    sub = spawn(subscriber_cmd(dump, 2 * FRAMES + 2, timeout=40, topics=bridge.topics, idle=3.0))
    wait_for_line(sub, "READY")
    with connect(ws_url(port, token)) as ws:
        wait_subscribed(ws)
    url = f"http://127.0.0.1:{port}/?token={token}&fake_xr=1&frames={FRAMES}&rate=60"
    flags = "--disable-background-networking --disable-component-update --disable-sync --no-first-run"
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", *flags.split()]
    cmd += [f"--user-data-dir={tmp_path / 'chromium'}", url]
    t_start = time.time()
    browser = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        wait_for_line(sub, "DONE", timeout=45)
    finally:
        os.killpg(browser.pid, signal.SIGTERM)  # chromium and its helpers: the group we started
        try:
            browser.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(browser.pid, signal.SIGKILL)
            browser.wait()
    got = read_dump(dump)
    for side in (0, 1):
        msgs = [g for g in got if g["handedness"] == side]
        tracked = [m for m in msgs if m["tracked"]]
        ks = [round((m["positions"][1][2] - 0.9) / 0.001) for m in tracked]
        # In order, and (best effort, a loaded machine) nearly all of them; each one exact below.
        assert ks == sorted(set(ks)) and set(ks) <= set(range(FRAMES)), ks
        assert len(ks) >= 0.9 * FRAMES and ks[-1] == FRAMES - 1, f"side {side}: frames {ks}"
        stamps = [m["stamp_ns"] * 1e-9 for m in tracked]
        assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
        assert t_start - 1 < stamps[0] < stamps[-1] < time.time() + 1  # clock-synced capture time
        for m, k in zip(tracked, ks, strict=True):
            pos, quat = _expected(side, k)
            assert all(m["valid"]) and m["frame_id"] == "quest_local_floor"
            np.testing.assert_allclose(m["positions"], pos, atol=1e-9)
            np.testing.assert_allclose(m["orientations"], quat, atol=1e-9)
            np.testing.assert_allclose(m["radii"], 0.008, atol=1e-7)
            np.testing.assert_allclose(m["positions"][PALM], 0.5 * (pos[11] + pos[12]), atol=1e-9)
