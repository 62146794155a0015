"""Recording a reference, no mirror (issue 31): the bridge's page in headless Chromium under IWER
streams the emulated hands → quest_bridge → hand_retargeter (real processes) → the bridge's relay →
the page draws each retargeted Shadow hand on the player's own tracked wrist, the joints the
retargeter holds at a limit (limit_audit's test) in red."""

from __future__ import annotations

import base64
import json
import os
import sys

import numpy as np
from apr_hand.spec import HAND_JOINTS
from capture_helpers import start_bridge
from test_webxr_page import driver_spec, left_skeleton
from webxr_support import TESTS, Chromium, iwer_init_script

# 15 cm below the eyes, 40 cm ahead: in view of a headset looking straight ahead
HANDS_IN_VIEW = {"left": [-0.1, 1.45, -0.4], "right": [0.1, 1.45, -0.4]}
CURLED = 1.7  # rad a phalanx (+0.05 per joint): the long fingers curl past the Shadow's 90° J1-J3 limits
J = {n: i for i, n in enumerate(HAND_JOINTS)}


def test_the_retargeted_hands_are_drawn_on_the_players_with_joints_at_a_limit_in_red(spawn, tmp_path):
    init_script = iwer_init_script()
    bridge, port, _, token = start_bridge(spawn, "max_rate:=1000.0")
    prefix = bridge.topics[0].rsplit("/", 2)[0]  # /tNNN/hands
    retargeter = [sys.executable, "-m", "apr_retarget.hand_retargeter", "--ros-args"]
    for side in ("left", "right"):
        retargeter += ["-p", f"{side}_skeleton_topic:={prefix}/{side}/skeleton"]
        retargeter += ["-p", f"{side}_joint_state_topic:={prefix}/{side}/joint_states"]
    spawn(retargeter)
    spec = driver_spec(*left_skeleton(CURLED), np.zeros(3))
    for side, position in HANDS_IN_VIEW.items():
        spec["hands"][side]["position"] = position
    browser = Chromium(tmp_path / "chromium")
    try:
        browser.open_page(f"http://127.0.0.1:{port}/?token={token}&probe=1", init_script)
        browser.evaluate(
            "aprDriver.device.position.set(0, 1.6, 0); aprDriver.device.quaternion.set(0, 0, 0, 1)"
        )
        browser.evaluate(f"aprDriver.load({json.dumps(spec)})")
        browser.evaluate("document.getElementById('start').click()", user_gesture=True)
        drawn = "aprStats.overlay.drawn > 10 && aprStats.overlay.probe"
        browser.wait_for(drawn, 60, "the retargeted hands drawn")
        stats = browser.evaluate("aprStats.overlay")
        wrists = browser.evaluate("({left: Array.from(aprStats.overlayWrist.left), "
                                  "right: Array.from(aprStats.overlayWrist.right)})")  # fmt: skip
        # the head-locked panel says how many joints are held at a limit
        browser.wait_for("(aprStats.overlay.line || '').includes('L ')", 10, "the panel's overlay line")
        line = browser.evaluate("aprStats.overlay.line")
        # the picture: the headset 20 cm from the hands, looking down at them
        browser.evaluate("aprDriver.device.position.set(0, 1.62, -0.18); "
                         "aprDriver.device.quaternion.set(-0.3827, 0, 0, 0.9239)")  # fmt: skip
        browser.wait_for(f"aprStats.overlay.drawn > {stats['drawn'] + 30}", 30, "frames from there")
        shot = browser.call("Page.captureScreenshot", format="png")
    finally:
        browser.close()
    # No mirror: the page asked for the overlay itself (auto) and got the view and frames.
    assert stats["subscribed"] and stats["views"] >= 1 and stats["frames"] > 0, stats
    # The curled long fingers sit at their upper limits (J1-J3, 90°): flagged for both hands.
    for side in ("left", "right"):
        limited = set(stats["limited"][side])
        want = {J[f + j] for f in ("FF", "MF", "RF", "LF") for j in ("J1", "J2", "J3")}
        assert want <= limited, (side, sorted(limited))
        assert J["LFJ5"] not in limited and J["FFJ4"] not in limited  # never driven, never flagged
    # Around the hands: red fingers at their limit, the rest of each hand in its colour, see-through.
    count = stats["probe"]["count"]
    assert count["limit"] > 50 and count["left"] > 50 and count["right"] > 50 and count["clear"] > 50, count
    # Each palm lies on its tracked wrist: its box within a palm's length of the wrist joint.
    for side in ("left", "right"):
        wrist = np.array(wrists[side]).reshape(4, 4).T[:3, 3]  # column-major → the translation
        assert np.linalg.norm(wrist - HANDS_IN_VIEW[side]) < 0.05, (side, wrist)
        palm = np.array(stats["probe"]["palms"][side])
        assert np.linalg.norm(palm - wrist) < 0.1, (side, palm, wrist)
    n_left, n_right = (int(v) for v in line.split("L ")[1].split(" R "))
    assert n_left >= 12 and n_right >= 12, line
    png = base64.b64decode(shot["data"])
    (tmp_path / "overlay_page.png").write_bytes(png)
    save = os.environ.get("APR_SAVE_OVERLAY_SCREENSHOT")  # docs/mirror.md's picture: docs/mirror/overlay.png
    if save:
        (TESTS.parent / save).write_bytes(png)
