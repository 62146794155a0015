"""The bridge's WebXR page in headless Chromium under Meta's IWER (an emulated Quest 3 with hand
tracking): IWER's hands are driven from a known skeleton, and the HandSkeletons the bridge publishes
(received by a subscriber in its own process) must match it after the REP-103 conversion.

Like a real Quest, IWER runs XRSession frame callbacks only once the session has a base layer, so a
page without one sends no frame at all and this test fails.
"""

from __future__ import annotations

import json
import time

import numpy as np
from apr_capture.axes import OPENXR_TO_REP103, quat_to_matrix
from apr_hand.openxr import JOINT_INDEX, NUM_JOINTS, PALM, WEBXR_JOINTS
from capture_helpers import read_dump, start_bridge, subscriber_cmd, wait_for_line, wait_subscribed, ws_url
from websockets.sync.client import connect
from webxr_support import Chromium, iwer_init_script

STEPS = 60  # animation frames during which the hands move (about 1 s)
STEP = np.array([0.0, 0.0005, 0.0])  # per frame, WebXR axes: 0.5 mm up
MIRROR = np.diag([-1.0, 1.0, 1.0, 1.0])  # IWER's right hand = left-hand offsets mirrored in x
# Each hand's origin in local-floor (WebXR axes) and its rotation (x, y, z, w).
HANDS = {
    "left": {"position": [-0.18, 0.82, -0.35], "quaternion": [-0.0868, 0.1305, 0.0114, 0.9876]},
    "right": {"position": [0.17, 0.84, -0.37], "quaternion": [-0.1218, -0.2164, -0.0271, 0.9684]},
}


def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [a for a in range(3) if a != axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def left_skeleton(curl: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A plausible left hand in WebXR axes relative to its origin: 25 joint poses (4x4) and radii.

    Fingers point along -Z (WebXR joints' bone axis), spread in x, each joint curled a little more
    (0.12 + 0.05 i rad about x, i = joint index). With ``curl`` the hand is arched as over a keyboard
    (the mirror test's): the long fingers' phalanges curl by ``curl`` + 0.05 i instead, and the
    fingers fan the other way.
    """
    mats, radii = [np.eye(4)], [0.02]
    spread = {
        "thumb": 0.035,
        "index-finger": 0.02,
        "middle-finger": 0.0,
        "ring-finger": -0.018,
        "pinky-finger": -0.034,
    }
    bones = [0.045, 0.04, 0.025, 0.02, 0.015]
    fan = 1.0 if curl is None else -1.0
    for f, (finger, x) in enumerate(spread.items()):
        names = [n for n in WEBXR_JOINTS if n.startswith(finger)]
        rot = _rot(1, fan * (0.3 - 0.15 * f))  # yaw: fingers fan out
        pos = np.array([x, -0.005 * f, -0.02])
        for i, _ in enumerate(names):
            arched = curl is not None and i >= 1 and finger != "thumb"
            rot = rot @ _rot(0, -(curl if arched else 0.12) - 0.05 * i)  # curl about x, more toward the tip
            m = np.eye(4)
            m[:3, :3], m[:3, 3] = rot, pos
            mats.append(m)
            radii.append(0.011 - 0.0012 * i - 0.0004 * f)
            pos = pos + rot @ np.array([0.0, 0.0, -bones[i]])
    return np.array(mats), np.array(radii)


def expected_hand(side: str, k: int) -> tuple[np.ndarray, np.ndarray]:
    """REP-103 positions (25, 3) and rotation matrices (25, 3, 3) of IWER's hand at step k."""
    offsets, _ = left_skeleton()
    if side == "right":
        offsets = MIRROR @ offsets @ MIRROR
    origin = np.eye(4)
    origin[:3, :3] = quat_to_matrix(
        np.array(HANDS[side]["quaternion"]) / np.linalg.norm(HANDS[side]["quaternion"])
    )
    origin[:3, 3] = np.array(HANDS[side]["position"]) + k * STEP
    world = origin @ offsets
    a = OPENXR_TO_REP103
    return world[:, :3, 3] @ a.T, a @ world[:, :3, :3] @ a.T


def driver_spec(offsets: np.ndarray, radii: np.ndarray, step: np.ndarray) -> dict:
    """iwer_driver.js's spec: both ``HANDS`` (the right one mirrored by IWER) with the left-hand joint
    ``offsets`` and ``radii``, moving by ``step`` per animation frame."""
    hands = {
        s: {**h, "quaternion": list(np.array(h["quaternion"]) / np.linalg.norm(h["quaternion"]))}
        for s, h in HANDS.items()
    }
    return {
        "joints": list(WEBXR_JOINTS),
        "offsets": [m.T.reshape(16).tolist() for m in offsets],  # column-major like WebXR
        "radii": radii.tolist(),
        "hands": hands,
        "step": step.tolist(),
    }


def _check_hand(msg: dict, side: str) -> int:
    """Which step k a published tracked hand shows; asserts every joint matches the skeleton there."""
    _, radii = left_skeleton()
    pos = np.array(msg["positions"])
    k0_wrist = expected_hand(side, 0)[0][0]
    k = round((pos[1, 2] - k0_wrist[2]) / STEP[1])  # REP-103 z = WebXR y: the wrist's height gives k
    exp_pos, exp_rot = expected_hand(side, k)
    # tol[any-x86] (block): the page's float32 matrices and the wire's 5 decimals: ≤ 5e-6 ≪ 1e-5
    np.testing.assert_allclose(pos[1:], exp_pos, atol=1e-5, err_msg=f"{side} positions at step {k}")
    got_rot = quat_to_matrix(np.array(msg["orientations"]))
    np.testing.assert_allclose(got_rot[1:], exp_rot, atol=1e-5, err_msg=f"{side} orientations at step {k}")
    np.testing.assert_allclose(msg["radii"][1:], radii, atol=1e-6)
    # Palm synthesis: midway between the middle metacarpal and proximal, oriented like the metacarpal.
    mc, px = JOINT_INDEX["middle_metacarpal"], JOINT_INDEX["middle_proximal"]
    np.testing.assert_allclose(pos[PALM], 0.5 * (exp_pos[mc - 1] + exp_pos[px - 1]), atol=1e-5)
    np.testing.assert_allclose(got_rot[PALM], exp_rot[mc - 1], atol=1e-5)
    np.testing.assert_allclose(msg["radii"][PALM], radii[mc - 1], atol=1e-6)
    assert msg["valid"] == [True] * NUM_JOINTS and msg["frame_id"] == "quest_local_floor"
    return k


def test_webxr_page_under_iwer_streams_known_skeleton(spawn, tmp_path):
    init_script = iwer_init_script()
    # max_rate high: the page paces itself to it and must send every frame. tracking_timeout_s long:
    # every "lost" message below then comes from the page itself, not from the bridge's watchdog.
    bridge, port, _, token = start_bridge(spawn, "max_rate:=1000.0", "tracking_timeout_s:=60.0")
    dump = tmp_path / "got.jsonl"
    sub = spawn(subscriber_cmd(dump, 100_000, timeout=90, topics=bridge.topics, idle=4.0))
    wait_for_line(sub, "READY")
    with connect(ws_url(port, token)) as ws:
        wait_subscribed(ws)
    t_start = time.time()
    browser = Chromium(tmp_path / "chromium")
    try:
        browser.call("Runtime.enable")
        browser.call("Page.enable")
        browser.call("Page.addScriptToEvaluateOnNewDocument", source=init_script)
        browser.call("Page.navigate", url=f"http://127.0.0.1:{port}/?token={token}")
        browser.wait_for(
            "window.aprDriver && window.aprStats && aprStats.syncs > 0 && "
            "!document.getElementById('start').disabled",
            20,
            "page connected to the bridge",
        )
        browser.evaluate(f"aprDriver.load({json.dumps(driver_spec(*left_skeleton(), STEP))})")
        browser.evaluate("document.getElementById('start').click()", user_gesture=True)  # a user's click
        browser.wait_for(
            "aprStats.sent >= 10", 20, "XR frames streamed (a session without a base layer gets none)"
        )
        stats = browser.evaluate("aprStats")
        assert (stats["mode"], stats["blend"], stats["clearAlpha"]) == ("immersive-ar", "alpha-blend", 0)
        assert stats["hands"] == {"left": True, "right": True} and stats["panelUpdates"] > 0
        browser.evaluate(f"aprDriver.run({STEPS})")
        sent = browser.wait_for("aprDriver.done && aprStats.sent", 30, "driver moved the hands")
        browser.wait_for(f"aprStats.sent >= {sent + 10}", 10, "frames after the last step")
        assert browser.evaluate("aprStats.state").startswith("streaming")
        # A system menu over the page: the hands are reported lost at once, streaming pauses.
        browser.evaluate("aprDriver.device.updateVisibilityState('visible-blurred')")
        browser.wait_for(
            "aprStats.visibility === 'visible-blurred' && aprStats.state.startsWith('paused')",
            10,
            "visibilitychange handled",
        )
        assert browser.evaluate("aprStats.lostSent") == 1
        sent = browser.evaluate("aprStats.sent")
        browser.evaluate("aprDriver.device.updateVisibilityState('visible')")
        browser.wait_for(
            f"aprStats.sent >= {sent + 10} && aprStats.hands.left && aprStats.hands.right",
            10,
            "streaming resumed",
        )
        browser.evaluate("document.getElementById('stop').click()")
        browser.wait_for(
            "aprStats.state.startsWith('session ended') && aprStats.lostSent === 2", 10, "session end handled"
        )
        # A second take in the same page: a new session on the same WebGL context.
        sent = browser.evaluate("aprStats.sent")
        browser.evaluate("document.getElementById('start').click()", user_gesture=True)
        browser.wait_for(f"aprStats.sent >= {sent + 10}", 20, "second session streamed")
        browser.evaluate("document.getElementById('stop').click()")
        browser.wait_for(
            "aprStats.lostSent === 3 && !document.getElementById('start').disabled", 10, "second end"
        )
        # A browser without fillPoses: the error is named on the page and the session is ended.
        browser.evaluate("delete XRFrame.prototype.fillPoses")
        browser.evaluate("document.getElementById('start').click()", user_gesture=True)
        browser.wait_for("aprStats.state.includes('lacks XRFrame.fillPoses')", 10, "missing fillPoses named")
        browser.wait_for(
            "!document.getElementById('start').disabled && !aprDriver.device.activeSession", 10, "ended"
        )
        assert browser.evaluate("aprStats.lostSent") == 3
        console_errors = [c for c in browser.console if c.startswith(("error", "exception"))]
        assert not console_errors, console_errors
    finally:
        browser.close()
    wait_for_line(sub, "DONE", timeout=30)
    got = read_dump(dump)
    for side_i, side in enumerate(("left", "right")):
        msgs = [g for g in got if g["handedness"] == side_i]
        stamps = [m["stamp_ns"] * 1e-9 for m in msgs]
        assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
        assert t_start - 1 < stamps[0] < stamps[-1] < time.time() + 1  # clock-synced capture time
        tracked = [m for m in msgs if m["tracked"]]
        ks = [_check_hand(m, side) for m in tracked]
        # In order and (best effort on a loaded machine) nearly every step; each one exact above.
        assert ks == sorted(ks) and set(ks) <= set(range(STEPS)), ks
        assert len(set(ks)) >= 0.8 * STEPS and ks[-1] == STEPS - 1, f"{side}: steps {sorted(set(ks))}"
        # tracked..., lost (menu), tracked again..., lost (end), second take, lost (end): three losses.
        runs = [m["tracked"] for i, m in enumerate(msgs) if i == 0 or m["tracked"] != msgs[i - 1]["tracked"]]
        assert runs == [True, False] * 3, runs
        lost = [m for m in msgs if not m["tracked"]]
        assert all(not any(m["valid"]) and m["confidence"] == 0.0 for m in lost)


def test_page_ships_no_emulator():
    """The page must only ever run on the headset's own WebXR runtime: no stand-in, no IWER."""
    from importlib import resources

    web = resources.files("apr_capture").joinpath("web")
    assert sorted(p.name for p in web.iterdir()) == ["hands.js", "index.html", "sim_view.js"]
    for name in ("hands.js", "index.html", "sim_view.js"):
        text = web.joinpath(name).read_text(encoding="utf-8").lower()
        assert "fake_xr" not in text and "iwer" not in text, name
