"""Test-only: a process publishing what hand_mirror publishes for a headset page (mirror/view,
sim/hands/{side}/joint_states, piano/keys, piano/notes) in namespace NS, until SIGINT (5 min at most).

    python tests/fake_mirror.py NS counting RATE     # stub view; frames stamped 0, 1, ...; a NaN frame
    python tests/fake_mirror.py NS fixed STATE_JSON  # the real view of the env's scene, one fixed state

``counting`` (tests/test_sim_relay.py): every arm joint = seq·1e-3, frame 5 also sends a NaN left
hand, a note-on every 10 frames, 50 frames a second. ``fixed`` (tests/test_sim_page.py): STATE_JSON
{"arm": {side: 27}, "keys": 88, "active": [k], "wrists": {side: 3}} placed by a calibration on those
resting wrists, a note on and off twice a second, 30 frames a second. Prints PUBLISHING when the
bridge has matched.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import time


def main(ns: str, mode: str, arg: str) -> None:
    import rclpy
    from apr_hand.qos import LATCHED_QOS, RELIABLE_QOS
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("fake_mirror", namespace=ns)
    view = node.create_publisher(String, "mirror/view", LATCHED_QOS)
    hands = {s: node.create_publisher(JointState, f"sim/hands/{s}/joint_states", RELIABLE_QOS)
             for s in ("left", "right")}  # fmt: skip
    keys = node.create_publisher(JointState, "piano/keys", RELIABLE_QOS)
    notes = node.create_publisher(JointState, "piano/notes", RELIABLE_QOS)
    msg = String()
    if mode == "fixed":
        state, rate = json.loads(arg), 30.0
        msg.data = _real_view(state)
    else:
        state, rate = None, float(arg)
        msg.data = json.dumps({"type": "sim_view", "version": 1, "placement": None,
                               "model": {"bodies": [], "boxes": []}})  # fmt: skip
    view.publish(msg)  # latched: the bridge gets it when it matches
    while notes.get_subscription_count() == 0 or view.get_subscription_count() == 0:
        time.sleep(0.01)
    stop: list[int] = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    print("PUBLISHING", flush=True)
    seq, t0 = 0, time.monotonic()
    while not stop and seq < int(rate * 300):
        stamp = (seq, 0)
        for side, pub in hands.items():
            pub.publish(_joints(stamp, state["arm"][side] if state else [seq * 1e-3] * 27))
        if state is None and seq == 5:
            hands["left"].publish(_joints(stamp, [math.nan] * 27))  # refused by the relay
        k = _joints(stamp, state["keys"] if state else [0.0] * 88)
        if state:
            k.effort = [1.0 if i in state["active"] else 0.0 for i in range(88)]
        keys.publish(k)
        note = _note(seq, state is not None)
        if note is not None:
            notes.publish(_joints(stamp, [note[0]], velocity=[note[1]]))
        seq += 1
        time.sleep(max(0.0, t0 + seq / rate - time.monotonic()))
    node.destroy_node()
    rclpy.try_shutdown()


def _note(seq: int, fixed: bool) -> tuple[float, float] | None:
    if fixed:  # on, then off, twice a second at 30 Hz
        return (64.0, 0.0 if seq % 30 else 96.0) if seq % 15 == 0 else None
    return (60.0 + seq // 10 % 20, 100.0) if seq % 10 == 0 else None


def _joints(stamp: tuple[int, int], position, velocity=()):
    from sensor_msgs.msg import JointState

    j = JointState()
    j.header.stamp.sec, j.header.stamp.nanosec = stamp
    j.position = [float(v) for v in position]
    j.velocity = [float(v) for v in velocity]
    return j


def _real_view(state: dict) -> str:
    """mirror/view of the env's scene for ``state``, placed as the mirror would by a calibration."""
    import mujoco
    import numpy as np
    from apr_sim.serve.mirror_calibration import Calibration
    from apr_sim.serve.sim_view import view_message
    from apr_sim.world.env_model import env_model
    from apr_sim.world.scene import scene_index

    model = env_model()
    data = mujoco.MjData(model)
    idx = scene_index(model)
    for s in ("left", "right"):
        data.qpos[idx.arm_qpos[s]] = state["arm"][s]
    data.qpos[idx.key_qpos] = state["keys"]
    mujoco.mj_forward(model, data)
    rest_wrists = {s: data.xpos[model.body(f"{s[0]}h_wrist").id].copy() for s in ("left", "right")}
    calibration = Calibration.from_wrists({s: np.array(w) for s, w in state["wrists"].items()})
    return view_message(model, calibration, rest_wrists, 1.0)


if __name__ == "__main__":
    main(*sys.argv[1:4])
