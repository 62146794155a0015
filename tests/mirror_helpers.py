"""Test helpers for the live mirror: a capture clip whose index fingers press known keys (made from
Shadow joint angles, so the retargeter gives those angles back), the keys the clip implies (forward
kinematics of the sim's hands at the mirror's calibrated rest pose), and a subscriber process that
dumps ``piano/notes`` and the sim hands' joint states (run as a script)."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

RATE_HZ = 30.0
T0 = 1_700_000_000.0
# The clip's hands in the player's frame (REP-103 of the tracking frame): the sim's hands-only model
# turned 180° about z (the player faces -x of the sim) and lifted to a table's height.
SIM_TO_PLAYER = np.diag([-1.0, -1.0, 1.0])
LIFT = np.array([0.0, 0.0, 0.7])
PRESS = {"J3": 0.7, "J2": 0.5}  # the index finger's press: MCP and PIP flexion added to the rest pose


def _index() -> dict[str, int]:
    from apr_hand.spec import HAND_JOINTS

    return {n: i for i, n in enumerate(HAND_JOINTS)}


def rest_pose() -> np.ndarray:
    """(24,) a relaxed hand inside the retargeter's unique region (flexions > 0, THJ4 >= 0.2)."""
    j = _index()
    q = np.zeros(24)
    for f in ("FF", "MF", "RF", "LF"):
        q[j[f + "J3"]], q[j[f + "J2"]], q[j[f + "J1"]] = 0.2, 0.3, 0.2
    q[j["THJ4"]], q[j["THJ5"]] = 0.3, 0.3
    return q


def press_pose() -> np.ndarray:
    """(24,) the rest pose with the index finger pressed."""
    j, q = _index(), rest_pose()
    for k, dq in PRESS.items():
        q[j["FF" + k]] += dq
    return q


def _bump(x: np.ndarray) -> np.ndarray:
    """0 → 1 → 0 over x in [0, 1]: ramp up 30 %, hold 40 %, ramp down 30 % (raised cosine)."""
    x = np.clip(x, 0.0, 1.0)
    up = 0.5 - 0.5 * np.cos(np.pi * np.clip(x / 0.3, 0, 1))
    down = 0.5 - 0.5 * np.cos(np.pi * np.clip((1 - x) / 0.3, 0, 1))
    return np.minimum(up, down)


@dataclass
class Press:
    """One index-finger press of the clip: hand, start (s), duration (s), wrist offset along the
    keyboard toward the higher keys (m, player's frame: −y)."""

    side: str
    start: float
    duration: float
    shift: float


@dataclass
class Clip:
    """A test clip: presses, tracking gaps per hand (start, end, s), and a re-acquired offset."""

    presses: list[Press]
    duration: float
    lost: dict[str, tuple[float, float]] = field(default_factory=dict)
    # After its gap the hand comes back this far (player frame, m) from where it was lost.
    return_offset: dict[str, np.ndarray] = field(default_factory=dict)

    def shift_at(self, side: str, t: float) -> float:
        """Wrist offset along the keyboard at t: the shift of the latest press begun by then, reached
        over the 0.3 s before that press starts."""
        shift = 0.0
        for p in self.presses:
            if p.side != side:
                continue
            a = np.clip((t - (p.start - 0.4)) / 0.3, 0.0, 1.0)
            shift = shift + (p.shift - shift) * float(a)
        return shift


def wrist_offsets(clip: Clip, side: str, t: float) -> np.ndarray:
    """The wrist displacement (player frame, m) of a hand at t relative to its rest."""
    d = np.array([0.0, -clip.shift_at(side, t), 0.0])
    if side in clip.lost and t >= clip.lost[side][1]:
        d = d + clip.return_offset.get(side, np.zeros(3))
    return d


def write_clip(path: Path, clip: Clip) -> Path:
    """Wire frames (OpenXR axes, JSON lines) of ``clip`` at 30 Hz for capture_replay."""
    from apr_capture.axes import from_rep103
    from apr_capture.wire import encode_frame, hand_to_wire
    from retarget_helpers import shadow_skeleton

    rest, pressed = rest_pose(), press_pose()
    n = int(round(clip.duration * RATE_HZ))
    t = np.arange(n) / RATE_HZ
    depth = {s: np.zeros(n) for s in ("left", "right")}
    for p in clip.presses:
        depth[p.side] = np.maximum(depth[p.side], _bump((t - p.start) / p.duration))
    lines = []
    cache: dict[tuple[str, float], np.ndarray] = {}
    for k, tk in enumerate(t):
        hands = []
        for side in ("left", "right"):
            lost = clip.lost.get(side)
            if lost and lost[0] <= tk < lost[1]:
                hands.append(hand_to_wire(side, None, tracked=False))
                continue
            a = round(float(depth[side][k]), 3)
            if (side, a) not in cache:
                q = rest + a * (pressed - rest)
                cache[(side, a)] = shadow_skeleton(side, q)[0]
            pos = cache[(side, a)] @ SIM_TO_PLAYER.T + LIFT + wrist_offsets(clip, side, tk)
            pos_xr, quat_xr = from_rep103(pos, np.tile([0.0, 0.0, 0.0, 1.0], (len(pos), 1)), "openxr")
            hands.append(hand_to_wire(side, pos_xr, quat_xr, np.full(len(pos), 0.01), decimals=6))
        lines.append(encode_frame(T0 + tk, hands, frame_id="quest_local_floor"))
    path.write_text("\n".join(lines) + "\n")
    return path


# ---------------------------------------------------------------- what the clip implies in the sim
def fingertip_xy(side: str, q: np.ndarray, slides: np.ndarray) -> tuple[float, float]:
    """(x, y) of the index fingertip site in the scene with the forearm slides and hand joints set."""
    import mujoco
    from apr_sim.world.env_model import env_model
    from apr_sim.world.scene import scene_index

    model = env_model()
    data = mujoco.MjData(model)
    idx = scene_index(model)
    arm = idx.arm_qpos[side]
    data.qpos[arm[:3]] = slides
    data.qpos[arm[3:]] = q
    mujoco.mj_kinematics(model, data)
    site = idx.fingertip_sites[("left", "right").index(side), 1]  # thumb, index, ...
    return float(data.site_xpos[site, 0]), float(data.site_xpos[site, 1])


def white_key_at(y: float, margin: float) -> int | None:
    """The white key whose width holds y with ``margin`` m to spare on each side, else None."""
    from apr_sim.world import piano_geometry as pg

    for k in pg.WHITE_KEYS:
        cy = pg.key_center(int(k))[1]
        if abs(y - cy) <= pg.WHITE_KEY_WIDTH / 2 - margin:
            return int(k)
    return None


def centred_rest_y(side: str, rest_x: float, rest_z: float) -> float:
    """The forearm ty that puts the pressed index fingertip on the centre of the nearest white key."""
    from apr_sim.world import piano_geometry as pg

    _, y = fingertip_xy(side, press_pose(), np.array([rest_x, 0.0, rest_z]))
    centres = np.array([pg.key_center(int(k))[1] for k in pg.WHITE_KEYS])
    return float(centres[np.argmin(np.abs(centres - y))] - y)


def expected_keys(clip: Clip, rest: dict[str, np.ndarray], scale: float = 1.0) -> list[tuple[str, int]]:
    """(side, key) of each press in time order: the white key under the pressed index fingertip at
    the rest slides plus the press's shift along the keyboard (player −y = keyboard +y)."""
    out = []
    for p in sorted(clip.presses, key=lambda p: p.start):
        slides = rest[p.side] + np.array([0.0, scale * p.shift, 0.0])
        x, y = fingertip_xy(p.side, press_pose(), slides)
        from apr_sim.world import piano_geometry as pg

        assert x > pg.BLACK_KEY_X + pg.BLACK_KEY_LENGTH / 2, "the clip's fingertip is over the black keys"
        key = white_key_at(y, margin=0.004)
        assert key is not None, f"the clip's {p.side} press at {p.start} s is not centred on a white key"
        out.append((p.side, key))
    return out


# ---------------------------------------------------------------- subscriber process
def subscriber_cmd(out: Path, namespace: str, timeout: float) -> list[str]:
    """Command of a process dumping piano/notes, piano/keys and sim/hands/*/joint_states as JSON lines
    into ``out`` (until SIGINT or ``timeout`` s); it prints READY once it sees the mirror's publishers."""
    return [sys.executable, str(Path(__file__)), "subscribe", str(out), namespace, str(timeout)]


def _subscribe_main(out: str, namespace: str, timeout: str) -> None:
    import signal

    import rclpy
    from apr_hand.qos import RELIABLE_QOS
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = [False]
    signal.signal(signal.SIGINT, lambda *_: stop.__setitem__(0, True))
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))
    node = rclpy.create_node("test_mirror_subscriber", namespace=namespace)
    fh = open(out, "w")  # noqa: SIM115 - closed below

    def on_msg(m: JointState, kind: str) -> None:
        rec = {
            "kind": kind,
            "recv": time.time(),
            "stamp": m.header.stamp.sec + m.header.stamp.nanosec * 1e-9,
            "name": list(m.name),
            "position": list(m.position),
            "velocity": list(m.velocity),
            "effort": list(m.effort),
        }
        fh.write(json.dumps(rec) + "\n")
        fh.flush()

    subs = {
        "notes": "piano/notes",
        "keys": "piano/keys",
        "left": "sim/hands/left/joint_states",
        "right": "sim/hands/right/joint_states",
    }
    for kind, topic in subs.items():
        node.create_subscription(JointState, topic, lambda m, k=kind: on_msg(m, k), RELIABLE_QOS)
    deadline = time.monotonic() + 30
    while (
        time.monotonic() < deadline
        and not stop[0]
        and any(node.count_publishers(t) == 0 for t in subs.values())
    ):
        rclpy.spin_once(node, timeout_sec=0.05)
    print("READY", flush=True)
    deadline = time.monotonic() + float(timeout)
    while time.monotonic() < deadline and not stop[0]:
        rclpy.spin_once(node, timeout_sec=0.05)
    fh.close()
    print("DONE", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def read_records(path: Path) -> list[dict]:
    """The subscriber's records."""
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


if __name__ == "__main__" and sys.argv[1] == "subscribe":
    _subscribe_main(*sys.argv[2:])
