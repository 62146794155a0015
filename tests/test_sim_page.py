"""The headset page draws the live mirror's sim (issue 31): a mirror-like publisher (the real view
model of the env's scene, placed by a calibration, a fixed sim state with two keys down, note events)
→ quest_bridge's sim relay → the bridge's own page in headless Chromium under IWER. The page's
forward kinematics must equal apr_sim.serve.sim_view's, the pixels where a hand and two keys must be
show them, the space around them stays see-through, and WebAudio plays the notes."""

from __future__ import annotations

import base64
import json
import os
import sys

import numpy as np
from apr_hand.spec import SIDES
from apr_sim.serve.sim_view import forward_kinematics, view_model
from apr_sim.world.env_model import env_model
from apr_sim.world.scene import scene_index
from capture_helpers import start_bridge, wait_for_line
from webxr_support import TESTS, Chromium, iwer_init_script

# The player's resting wrists (REP-103, local-floor): 45 cm ahead of the headset, 25 cm below the eyes.
WRISTS = {"left": [0.45, 0.15, 1.35], "right": [0.45, -0.15, 1.35]}
ACTIVE_KEYS = (44, 46)  # white keys (F, G) near the keyboard's middle, between the two hands


def _sim_state() -> dict:
    """Both sim hands at the mirror's rest pose (slides at rest, joints at 0 clipped to their ranges),
    ACTIVE_KEYS held fully down."""
    model = env_model()
    idx = scene_index(model)
    lo, hi = model.jnt_range.T
    joint_at = {int(model.jnt_qposadr[j]): j for j in range(model.njnt)}
    arm = {}
    for s in SIDES:
        q = np.zeros(27)
        q[:3] = [0.06, 0.0, -0.05]  # hand_mirror's default rest_x, {side}_rest_y, rest_z
        for i, adr in enumerate(idx.arm_qpos[s][3:], start=3):
            j = joint_at[int(adr)]
            if model.jnt_limited[j]:
                q[i] = np.clip(0.0, lo[j], hi[j])
        arm[s] = q.tolist()
    keys = np.zeros(88)
    for k in ACTIVE_KEYS:
        j = [j for j in range(model.njnt) if model.joint(j).name == f"key_{k:02d}"][0]
        keys[k] = hi[j]
    return {"arm": arm, "keys": keys.tolist(), "active": list(ACTIVE_KEYS), "wrists": WRISTS}


def test_the_page_draws_the_sim_hands_and_keyboard_and_plays_the_notes(spawn, tmp_path):
    init_script = iwer_init_script()
    bridge, port, _, token = start_bridge(spawn)
    ns = bridge.topics[0].rsplit("/", 3)[0]  # /tNNN/hands/left/skeleton: the relay listens in /tNNN
    state = _sim_state()
    mirror = spawn([sys.executable, str(TESTS / "fake_mirror.py"), ns, "fixed", json.dumps(state)])
    wait_for_line(mirror, "PUBLISHING", timeout=60)
    browser = Chromium(tmp_path / "chromium")
    try:
        browser.open_page(f"http://127.0.0.1:{port}/?token={token}&probe=1", init_script)
        # the headset at eye height, looking ahead (-z): the calibration put the keys below its gaze
        browser.evaluate(
            "aprDriver.device.position.set(0, 1.6, 0); aprDriver.device.quaternion.set(0, 0, 0, 1)"
        )
        browser.evaluate("document.getElementById('start').click()", user_gesture=True)
        drawn = "aprStats.sim.views > 0 && aprStats.sim.frames > 0 && aprStats.sim.drawn > 10"
        heard = "aprStats.sim.probe && aprStats.sim.notesPlayed >= 2"
        browser.wait_for(f"{drawn} && {heard}", 60, "the sim drawn and heard")
        stats = browser.evaluate("aprStats.sim")
        # The headset loses the left hand: the mirror holds it, the page says so and keeps drawing it.
        drawn = stats["drawn"]
        browser.evaluate("aprDriver.device.hands.left.connected = false")
        held = "!aprStats.hands.left && aprStats.sim.line.includes('L held')"
        held += f" && aprStats.sim.drawn > {drawn + 10}"
        browser.wait_for(held, 30, "the lost hand shown as held, the sim still drawn")
        assert browser.evaluate("aprStats.sim.probe.hand.rgba")[3] > 150  # its sim palm still there
        browser.evaluate("aprDriver.device.hands.left.connected = true")
        browser.wait_for("aprStats.hands.left && aprStats.sim.line.includes('L ok')", 30, "the hand back")
        poses = np.array(browser.evaluate("Array.from(window.aprSimPoses)")).reshape(-1, 7)
        shot = browser.call("Page.captureScreenshot", format="png")
    finally:
        browser.close()
    # The page's forward kinematics is the Python reference's, to round-off.
    view = view_model(env_model())
    arm_q = {s: np.array(state["arm"][s]) for s in SIDES}
    centres, quats = forward_kinematics(view, arm_q, np.array(state["keys"]))
    # tol[any-x86]: JavaScript doubles and numpy doubles, the same operations in another order
    np.testing.assert_allclose(poses[:, :3], centres, atol=1e-9)
    same_sign = np.sign(poses[:, 3:4] * quats[:, :1] + 1e-30)  # q and -q are one rotation
    np.testing.assert_allclose(poses[:, 3:] * same_sign, quats, atol=1e-9)  # tol[any-x86]: as above
    assert stats["calibrated"] and stats["boxes"] == len(view["boxes"])
    assert stats["active"] == list(ACTIVE_KEYS)  # the keys drawn down are piano/keys' active ones
    probe = stats["probe"]
    r, g, b, a = probe["hand"]["rgba"]
    assert a > 150 and b > r, probe  # the left hand's palm, drawn blue
    r, g, b, a = probe["key"]["rgba"]
    assert a > 150 and min(r, g, b) > 120, probe  # a white key in the middle of the view
    r, g, b, a = probe["active"]["rgba"]
    assert a > 150 and g > r + 40 and g > b + 40, probe  # a key held down, drawn green
    assert probe["corner"][3] == 0, probe  # passthrough around the sim
    assert stats["notesPlayed"] >= 2 and stats["notesStopped"] >= 1 and stats["missed"] == 0
    png = base64.b64decode(shot["data"])
    (tmp_path / "sim_page.png").write_bytes(png)
    save = os.environ.get("APR_SAVE_SCREENSHOT")  # docs/mirror.md's picture: docs/mirror/headset_sim.png
    if save:
        (TESTS.parent / save).write_bytes(png)
