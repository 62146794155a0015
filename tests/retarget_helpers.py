"""Test helpers for retargeting: skeletons from the Shadow model's own FK, bags written with rosbags,
and the publisher / subscriber processes of the live hand_retargeter test (run as scripts)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import mujoco
import numpy as np

REPO = Path(__file__).resolve().parents[1]
MSG_FILE = REPO / "src" / "apr_msgs" / "msg" / "HandSkeleton.msg"
SKELETON_TYPE = "apr_msgs/msg/HandSkeleton"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
# Distance of the synthetic metacarpal joints behind the knuckles, along the palm axis (m).
METACARPAL_BACK = 0.06
TIP_LENGTH = 0.026


def shadow_skeleton(side: str, q24: np.ndarray) -> np.ndarray:
    """OpenXR joint positions (T, 26, 3) read off ``mj_kinematics`` of ``hands_model()`` posed at q24.

    Points lie on the Shadow segments' axes, so their bone vectors are the segments' z axes:
    wrist / palm on the palm body's z axis, proximal joints at the knuckles, metacarpals
    METACARPAL_BACK behind them along the palm axis, tips TIP_LENGTH along each distal body.
    """
    from apr_hand.model import arm_qpos_addresses, hands_model
    from apr_hand.openxr import JOINT_INDEX, NUM_JOINTS
    from apr_hand.spec import PREFIX

    model = hands_model()
    data = mujoco.MjData(model)
    pre = PREFIX[side]
    adr = arm_qpos_addresses(model, side)[3:]
    q24 = np.atleast_2d(q24)
    out = np.zeros((len(q24), NUM_JOINTS, 3))

    def frame(body: str) -> tuple[np.ndarray, np.ndarray]:
        b = data.body(pre + body)
        return b.xpos.copy(), b.xmat.reshape(3, 3).copy()

    for i, q in enumerate(q24):
        data.qpos[:] = model.qpos0
        data.qpos[adr] = q
        mujoco.mj_kinematics(model, data)
        palm_x, palm_r = frame("palm")
        out[i, JOINT_INDEX["wrist"]] = palm_x
        out[i, JOINT_INDEX["palm"]] = palm_x + palm_r @ [0, 0, 0.05]
        for f, code in (("index", "ff"), ("middle", "mf"), ("ring", "rf"), ("little", "lf")):
            prox = frame(code + "proximal")[0]
            out[i, JOINT_INDEX[f"{f}_proximal"]] = prox
            out[i, JOINT_INDEX[f"{f}_metacarpal"]] = prox - METACARPAL_BACK * palm_r[:, 2]
            out[i, JOINT_INDEX[f"{f}_intermediate"]] = frame(code + "middle")[0]
            dx, dr = frame(code + "distal")
            out[i, JOINT_INDEX[f"{f}_distal"]] = dx
            out[i, JOINT_INDEX[f"{f}_tip"]] = dx + dr @ [0, 0, TIP_LENGTH]
        out[i, JOINT_INDEX["thumb_metacarpal"]] = frame("thbase")[0]
        out[i, JOINT_INDEX["thumb_proximal"]] = frame("thhub")[0]
        dx, dr = frame("thdistal")
        out[i, JOINT_INDEX["thumb_distal"]] = dx
        out[i, JOINT_INDEX["thumb_tip"]] = dx + dr @ [0, 0, TIP_LENGTH]
    return out


def random_shadow_pose(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 24) HAND_JOINTS angles inside the limits, in the region where the retargeter's inverse is
    unique: flexions > 0 (angles are unsigned), J4 = LFJ5 = 0, thumb elevation THJ4 >= 0.2."""
    from apr_hand.spec import HAND_JOINTS

    j = {name: i for i, name in enumerate(HAND_JOINTS)}
    q = np.zeros((n, len(HAND_JOINTS)))
    q[:, j["WRJ2"]] = rng.uniform(-0.5, 0.15, n)
    q[:, j["WRJ1"]] = rng.uniform(-0.65, 0.45, n)
    for f in ("FF", "MF", "RF", "LF"):
        for k in ("J3", "J2", "J1"):
            q[:, j[f + k]] = rng.uniform(0.05, 1.5, n)
    q[:, j["THJ5"]] = rng.uniform(-0.95, 0.95, n)
    q[:, j["THJ4"]] = rng.uniform(0.2, 1.15, n)
    q[:, j["THJ3"]] = rng.uniform(-0.19, 0.19, n)
    q[:, j["THJ2"]] = rng.uniform(-0.65, 0.65, n)
    q[:, j["THJ1"]] = rng.uniform(-0.24, 1.5, n)
    return q


def shadow_thumb_tip_in_palm(side: str, q24: np.ndarray) -> np.ndarray:
    """(T, 3) Shadow thumb tip (TIP_LENGTH along thdistal) in the palm body's frame, by mj_kinematics;
    the left hand's x is flipped so both sides read in the canonical (right-hand) coordinates."""
    from apr_hand.model import arm_qpos_addresses, hands_model
    from apr_hand.spec import PREFIX

    model = hands_model()
    data = mujoco.MjData(model)
    adr = arm_qpos_addresses(model, side)[3:]
    out = []
    for q in np.atleast_2d(q24):
        data.qpos[:] = model.qpos0
        data.qpos[adr] = q
        mujoco.mj_kinematics(model, data)
        palm, dist = data.body(PREFIX[side] + "palm"), data.body(PREFIX[side] + "thdistal")
        tip = dist.xpos + dist.xmat.reshape(3, 3) @ [0, 0, TIP_LENGTH]
        local = palm.xmat.reshape(3, 3).T @ (tip - palm.xpos)
        out.append(local * ([-1, 1, 1] if side == "left" else [1, 1, 1]))
    return np.array(out)


# ----------------------------------------------------------------------------- bags written with rosbags
def _store():
    from apr_learning.dataset.bag_reader import bag_typestore

    return bag_typestore()


def _stamp(store, t: float):
    ns = round(t * 1e9)
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def skeleton_message(store, side: str, t: float, positions: np.ndarray, valid: bool = True):
    """A rosbags HandSkeleton object (identity orientations, 1 cm radii)."""
    T = store.types
    poses = [
        T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        )
        for p in positions
    ]
    return T[SKELETON_TYPE](
        header=T["std_msgs/msg/Header"](stamp=_stamp(store, t), frame_id="tracking"),
        handedness=0 if side == "left" else 1,
        tracked=bool(valid),
        confidence=1.0 if valid else 0.0,
        poses=poses,
        radii=np.full(26, 0.01, dtype=np.float32),
        valid=np.full(26, bool(valid)),
    )


def joint_state_message(store, t: float, names: list[str], q: np.ndarray):
    """A rosbags sensor_msgs/JointState object."""
    T = store.types
    return T[JOINT_STATE_TYPE](
        header=T["std_msgs/msg/Header"](stamp=_stamp(store, t), frame_id=""),
        name=list(names),
        position=np.ascontiguousarray(q, dtype=np.float64),
        velocity=np.zeros(0),
        effort=np.zeros(0),
    )


def write_bag(path: Path, topics: dict[str, tuple[str, list]], storage: str = "mcap") -> Path:
    """Write {topic: (msgtype, [(t, message), ...])} to a rosbag2 directory with rosbags' Writer."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = _store()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = {t: writer.add_connection(t, m, typestore=store) for t, (m, _) in topics.items()}
        stream = sorted((t_msg, topic, msg) for topic, (_, msgs) in topics.items() for t_msg, msg in msgs)
        for t_msg, topic, msg in stream:
            writer.write(conns[topic], round(t_msg * 1e9), store.serialize_cdr(msg, topics[topic][0]))
    return path


def skeleton_bag(path: Path, stamps: dict[str, np.ndarray], valid=None, nan_at=None, storage="mcap") -> Path:
    """A two-hand skeleton bag of the analytic human hand, pose a smooth function of time."""
    store = _store()
    topics = {}
    for side, ts in stamps.items():
        msgs = []
        for k, t in enumerate(ts):
            pos = smooth_skeleton(side, float(t))
            if nan_at is not None and k in nan_at:
                pos = pos.copy()
                pos[4] = np.nan
            ok = True if valid is None else bool(valid[side][k])
            msgs.append((float(t), skeleton_message(store, side, float(t), pos, ok)))
        topics[f"/apr/hands/{side}/skeleton"] = (SKELETON_TYPE, msgs)
    return write_bag(path, topics, storage)


def smooth_pose(t: float):
    """An anatomical pose, smooth in time t (s): what the bags' skeletons show."""
    from apr_retarget.synthetic_hand import HumanPose

    k = np.arange(12).reshape(4, 3)
    flexion = 0.2 + 0.5 * (1 + np.sin(1.3 * t + 0.4 * k))
    wrist = np.array([0.2 * np.sin(0.9 * t), 0.3 * np.sin(0.7 * t + 0.3), 0.1 * np.sin(0.5 * t)])
    return HumanPose(flexion=flexion, wrist=wrist, thumb_curl=np.array([0.2 + 0.1 * np.sin(t), 0.3]))


def smooth_skeleton(side: str, t: float) -> np.ndarray:
    from apr_retarget.synthetic_hand import human_skeleton
    from apr_retarget.wrist import PALM_DOWN_REFERENCE

    return human_skeleton(smooth_pose(t), 1, side, PALM_DOWN_REFERENCE["right"], np.array([0.3, 0.0, 1.0]))[
        0
    ][0]


# ----------------------------------------------------------------------------- live-test processes
LIVE_FRAMES = 200
LIVE_RATE = 30.0  # Hz: frame i is stamped i / LIVE_RATE s (the Quest's capture rate)
LIVE_ORIGIN = {"left": (0.3, 0.12, 1.0), "right": (0.3, -0.12, 1.0)}


def live_invalid(i: int) -> bool:
    """Frames the node must not retarget: untracked ones (i % 5 == 2, poses NaN) and ones marked
    valid that carry a NaN pose anyway (i % 7 == 4)."""
    return i % 5 == 2 or i % 7 == 4


def live_pose(i: float):
    """The known anatomical pose of live frame i (wrist relative to the palm-down neutral pose);
    smooth in i, so fractional i gives the pose between frames."""
    from apr_retarget.synthetic_hand import HumanPose

    k = np.arange(12).reshape(4, 3)
    flexion = 0.1 + 1.3 * (0.5 + 0.5 * np.sin(0.11 * i + 0.7 * k))
    wrist = np.array([0.35 * np.sin(0.05 * i), 0.45 * np.cos(0.07 * i), 0.3 * np.sin(0.03 * i)])
    return HumanPose(flexion=flexion, wrist=wrist, thumb_curl=np.array([0.2, 0.3]))


def live_skeleton(side: str, i: float) -> np.ndarray:
    """(26, 3) positions of live frame i: the hand palm-down, fingers along +x of the tracking frame."""
    from apr_retarget.synthetic_hand import human_skeleton
    from apr_retarget.wrist import PALM_DOWN_REFERENCE

    pos, _ = human_skeleton(live_pose(i), 1, side, PALM_DOWN_REFERENCE["right"], np.array(LIVE_ORIGIN[side]))
    return pos[0]


def _skeleton_msg(side: str, i: int):
    from geometry_msgs.msg import Pose

    from apr_msgs.msg import HandSkeleton

    msg = HandSkeleton()
    ns = round(i / LIVE_RATE * 1e9)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
    msg.header.frame_id = "tracking"
    msg.handedness = HandSkeleton.LEFT if side == "left" else HandSkeleton.RIGHT
    bad = i % 5 == 2
    msg.tracked = not bad
    msg.confidence = 0.0 if bad else 1.0
    pos = np.full((26, 3), np.nan) if bad else live_skeleton(side, i)
    if i % 7 == 4 and not bad:
        pos[9, 1] = np.nan  # a corrupt pose in a frame that claims to be valid
    poses = []
    for p in pos:
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
        pose.orientation.w = 1.0
        poses.append(pose)
    msg.poses = poses
    msg.radii = [0.01] * 26
    msg.valid = [not bad] * 26
    return msg


def run_publisher(timeout: float = 60.0) -> int:
    """Publish live frames 0..LIVE_FRAMES-1 on both skeleton topics at 100 Hz, once matched."""
    import time

    import rclpy
    from rclpy.qos import qos_profile_sensor_data

    from apr_msgs.msg import HandSkeleton

    rclpy.init()
    node = rclpy.create_node("test_skeleton_publisher")
    pubs = {
        s: node.create_publisher(HandSkeleton, f"/apr/hands/{s}/skeleton", qos_profile_sensor_data)
        for s in ("left", "right")
    }
    deadline = time.monotonic() + timeout
    while any(p.get_subscription_count() == 0 for p in pubs.values()):
        if time.monotonic() > deadline:
            return 1
        rclpy.spin_once(node, timeout_sec=0.05)
    msgs = {s: [_skeleton_msg(s, i) for i in range(LIVE_FRAMES)] for s in pubs}
    i = 0
    try:
        while time.monotonic() < deadline:
            for s, pub in pubs.items():
                pub.publish(msgs[s][i % LIVE_FRAMES])
            i += 1
            time.sleep(0.01)  # publishing rate, not a wait for matching
    except KeyboardInterrupt:
        pass
    return 0


def run_subscriber(out_path: str, want: int = 40, timeout: float = 60.0) -> int:
    """Collect joint states of both hands; write them as JSON once ``want`` distinct frames arrived."""
    import time

    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node("test_joint_state_subscriber")
    got: dict[str, dict[int, tuple[list[str], list[float], str, list[float]]]] = {"left": {}, "right": {}}

    def on_msg(side: str, msg: JointState) -> None:
        i = round((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec) * LIVE_RATE)
        got[side][i] = (list(msg.name), list(msg.position), msg.header.frame_id, list(msg.effort))

    for s in got:
        node.create_subscription(
            JointState, f"/apr/hands/{s}/joint_states", lambda m, s=s: on_msg(s, m), qos_profile_sensor_data
        )
    deadline = time.monotonic() + timeout
    while min(len(v) for v in got.values()) < want:
        if time.monotonic() > deadline:
            print({k: len(v) for k, v in got.items()}, flush=True)
            return 1
        rclpy.spin_once(node, timeout_sec=0.05)
    Path(out_path).write_text(json.dumps({s: {str(k): v for k, v in d.items()} for s, d in got.items()}))
    return 0


if __name__ == "__main__":
    mode = sys.argv[1]
    sys.exit(run_publisher() if mode == "publish" else run_subscriber(sys.argv[2]))
