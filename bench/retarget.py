"""Benchmark retargeting: batched frames/s, per-frame latency (node path), FK heights, bag -> dataset msgs/s.

Every number comes with a baseline measured in the same run (CPU timings swing between runs):
  * per-frame latency vs one small numpy op and vs the 0.2 ms budget of the issue,
  * batched FK heights vs a loop of mj_kinematics,
  * bag -> dataset vs reading + deserialising the same bag with rosbags alone.
Run: python bench/retarget.py [--frames 3000] [--seconds 20]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def best_of(fn, repeat: int = 5, number: int = 1) -> float:
    """Best CPU time (process_time: this process's compute, not time spent waiting for a core on a
    shared machine) of ``number`` calls, over ``repeat`` tries (s per call)."""
    best = np.inf
    for _ in range(repeat):
        t = time.process_time()
        for _ in range(number):
            fn()
        best = min(best, (time.process_time() - t) / number)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--seconds", type=float, default=20.0, help="bag length for bag -> dataset")
    args = parser.parse_args()

    from apr_hand.features import fingertip_heights
    from apr_hand.model import arm_qpos_addresses, hands_model
    from apr_retarget.retarget import StreamRetargeter, retarget
    from apr_retarget.skeleton import skeleton_positions
    from apr_retarget.synthetic_hand import HumanPose, human_skeleton, random_rotation

    rng = np.random.default_rng(0)
    n = args.frames
    pose = HumanPose(
        flexion=rng.uniform(0, 1.5, (n, 4, 3)),
        wrist=rng.uniform(-0.4, 0.4, (n, 3)),
        thumb_spread=rng.uniform(0, 0.4, n),
        thumb_oppose=rng.uniform(0, 0.7, n),
        thumb_curl=rng.uniform(0, 0.8, (n, 2)),
    )
    pos, _ = human_skeleton(pose, n, "right", random_rotation(rng), np.array([0.3, 0.0, 1.0]))

    small = np.ones((26, 3))
    t_op = best_of(lambda: small * small, number=2000)
    t_batch = best_of(lambda: retarget(pos, "right"), repeat=3)
    stream = StreamRetargeter("right")
    stream(pos[0])
    t_frame = best_of(lambda: stream(pos[7]), number=500)
    print(f"numpy baseline: one (26,3) multiply {t_op * 1e6:.2f} us")
    print(f"batched retarget: {n / t_batch:,.0f} frames/s ({n} frames in {t_batch * 1e3:.1f} ms)")
    print(f"per-frame retarget (StreamRetargeter): {t_frame * 1e3:.3f} ms "
          f"= {t_frame / t_op:.0f} numpy ops, {t_frame / 2e-4:.2f}x the 0.2 ms budget")  # fmt: skip

    try:
        from sensor_msgs.msg import JointState

        from apr_msgs.msg import HandSkeleton

        msg = HandSkeleton()
        for p, xyz in zip(msg.poses, pos[7].tolist(), strict=True):
            p.position.x, p.position.y, p.position.z = xyz

        def node_path() -> None:
            q = stream(skeleton_positions(msg))
            out = JointState()
            out.position = q.tolist()

        t_node = best_of(node_path, number=300)
        print(f"node callback compute (msg -> angles -> JointState): {t_node * 1e3:.3f} ms "
              f"({t_node / 2e-4:.2f}x budget)")  # fmt: skip
    except ImportError as exc:  # rclpy not importable here
        print(f"node callback: skipped ({exc})")

    q24 = retarget(pos, "right")
    t_fk = best_of(lambda: fingertip_heights("right", q24), repeat=3)
    model = hands_model()
    data = mujoco.MjData(model)
    adr = arm_qpos_addresses(model, "right")[3:]

    def mj_loop() -> None:
        for q in q24:
            data.qpos[adr] = q
            mujoco.mj_kinematics(model, data)

    t_mj = best_of(mj_loop, repeat=2)
    print(f"fingertip heights (batched numpy FK): {n / t_fk:,.0f} frames/s; mj_kinematics loop "
          f"{n / t_mj:,.0f} frames/s; ratio {t_mj / t_fk:.1f}x")  # fmt: skip

    from apr_learning.dataset.bag_reader import bag_typestore
    from apr_learning.dataset.build import build_dataset
    from retarget_helpers import skeleton_bag
    from rosbags.rosbag2 import Reader

    with tempfile.TemporaryDirectory() as tmp:
        stamps = np.arange(int(args.seconds * 30)) / 30.0
        bag = skeleton_bag(Path(tmp) / "bench", {"left": stamps, "right": stamps + 0.003})
        n_msgs = 2 * len(stamps)
        store = bag_typestore()

        def read_only() -> None:
            with Reader(bag) as reader:
                for conn, _, raw in reader.messages():
                    store.deserialize_cdr(raw, conn.msgtype)

        t_read = best_of(read_only, repeat=2)
        t_ds = best_of(lambda: build_dataset([bag]), repeat=2)
        print(f"bag -> dataset: {n_msgs / t_ds:,.0f} messages/s ({n_msgs} msgs, {t_ds:.2f} s); rosbags read "
              f"+ deserialise alone {n_msgs / t_read:,.0f} msgs/s; ratio {t_ds / t_read:.2f}x")  # fmt: skip


if __name__ == "__main__":
    main()
