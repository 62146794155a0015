"""Tests of apr_learning.eval.metrics: scoring a JointState rosbag2 and a rollout .npz, API and CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from apr_hand.spec import ARM_JOINTS, FEATURE_JOINTS, HAND_JOINTS, prefixed
from apr_learning.eval.metrics import (
    BagReadError,
    MetricInputError,
    bse,
    cpsi,
    fac,
    feature_joint_ranges,
    score_path,
    score_rollout,
)
from apr_learning.eval.rollout import Rollout, RolloutFormatError, load_rollout, save_rollout

HAND_TO_FEATURE = [HAND_JOINTS.index(j) for j in FEATURE_JOINTS]


def _trajectory(seed: int, t: int) -> np.ndarray:
    """(T, 24) angles inside the joint limits (a smooth random walk)."""
    rng = np.random.default_rng(seed)
    lo, hi = feature_joint_ranges("right")
    q = np.zeros((t, 24))
    phase = rng.uniform(0, 2 * np.pi, 18)
    s = np.linspace(0, 3, t)[:, None]
    q[:, HAND_TO_FEATURE] = lo + (hi - lo) * (0.5 + 0.45 * np.sin(s + phase))
    return q


def _write_joint_state_bag(path: Path, q_by_side: dict[str, np.ndarray], storage: str = "mcap") -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    JointState = ts.types["sensor_msgs/msg/JointState"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = {
            side: writer.add_connection(
                f"/apr/hands/{side}/joint_states", JointState.__msgtype__, typestore=ts
            )
            for side in q_by_side
        }
        # a distractor topic of another type must be ignored
        other = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        writer.write(
            other, 1, ts.serialize_cdr(ts.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String")
        )
        for side, q in q_by_side.items():
            for i, q24 in enumerate(q):
                stamp_ns = 1_000_000_000 + i * 33_000_000 + (side == "right") * 7_000_000
                pos = np.concatenate([[0.01, 0.02, 0.03], q24])  # forearm slides first, as in ARM_JOINTS
                msg = JointState(
                    header=Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=""),
                    name=prefixed(side, ARM_JOINTS),
                    position=pos.astype(np.float64),
                    velocity=np.zeros(0),
                    effort=np.zeros(0),
                )
                writer.write(conns[side], stamp_ns, ts.serialize_cdr(msg, JointState.__msgtype__))


def _expected(q_by_side: dict[str, np.ndarray]) -> dict[str, float]:
    per = {}
    for side, q in q_by_side.items():
        q18 = q[:, HAND_TO_FEATURE]
        lo, hi = feature_joint_ranges(side)
        per[side] = {"cpsi": cpsi(q18, lo, hi), "bse": bse(q18), "fac": fac(q18)}
    return {m: float(np.mean([p[m] for p in per.values()])) for m in ("cpsi", "bse", "fac")}


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_score_bag_matches_direct_computation(tmp_path: Path, storage: str):
    q = {"left": _trajectory(0, 40), "right": _trajectory(1, 55)}  # hands sampled at different rates
    bag = tmp_path / "capture"
    _write_joint_state_bag(bag, q, storage)
    out = score_path(bag)
    assert out["kind"] == "bag"
    m = out["metrics"]
    for k, v in _expected(q).items():
        # tol[any-x86]: the same float64 formulas on the same joint values; rel 1e-9 ≫ reordering
        assert m[k] == pytest.approx(v, rel=1e-9)
    assert m["left_num_samples"] == 40 and m["right_num_samples"] == 55
    # tol[any-x86]: float64 stamps; rel 1e-6 ≫ round-off
    assert m["left_duration_s"] == pytest.approx(39 * 0.033)
    assert 0 < m["cpsi"] < 1  # inside the limits


def test_bag_with_one_hand_and_errors(tmp_path: Path):
    q = {"right": _trajectory(3, 10)}
    _write_joint_state_bag(tmp_path / "right_only", q)
    m = score_path(tmp_path / "right_only")["metrics"]
    # tol[any-x86]: the same float64 formulas on the same joint values; rel 1e-6 ≫ ulp
    assert m["bse"] == pytest.approx(_expected(q)["bse"]) and "left_bse" not in m
    with pytest.raises(MetricInputError, match="no such recording"):
        score_path(tmp_path / "missing")
    (tmp_path / "junk").mkdir()
    with pytest.raises(BagReadError, match="cannot open"):
        score_path(tmp_path / "junk")


def _rollout(t: int = 30) -> Rollout:
    rng = np.random.default_rng(5)
    hj = np.stack([_trajectory(6, t), _trajectory(7, t)], axis=1)
    goal = rng.random((t, 88)) < 0.03
    act = goal.copy()
    act[::3] = False  # every third step silent → misses there
    sus = np.arange(t) % 10 < 5
    return Rollout(
        hand_joints=hj,
        key_activation=act,
        goal_keys=goal,
        sustain_activation=sus,
        goal_sustain=sus,
        reward_task=np.ones(t),
        control_dt=0.05,
        meta={"song": "unit", "method": "apr"},
    )


def test_rollout_roundtrip_and_scores(tmp_path: Path):
    r = _rollout()
    path = save_rollout(tmp_path / "ep", r)
    assert path.name == "ep.npz"
    back = load_rollout(path)
    # tol[any-x86]: float32 storage of O(1) angles: ≤ 1.2e-7 ≪ 1e-6
    np.testing.assert_allclose(back.hand_joints, r.hand_joints, atol=1e-6)
    assert back.meta == r.meta and back.control_dt == 0.05
    s = score_rollout(back)
    assert s["precision"] == 1.0 and s["sustain_f1"] == 1.0 and s["num_steps"] == 30
    assert 0 < s["recall"] < 1 and s["return_task"] == 30
    q = {"left": r.hand_joints[:, 0], "right": r.hand_joints[:, 1]}
    for k, v in _expected(q).items():
        # tol[any-x86]: metrics of float32-stored joints: ~1e-7 relative ≪ 1e-5
        assert s[k] == pytest.approx(v, rel=1e-5)


def test_rollout_format_errors(tmp_path: Path):
    r = _rollout()
    r.goal_keys = r.goal_keys[:5]
    with pytest.raises(RolloutFormatError, match="goal_keys"):
        save_rollout(tmp_path / "bad.npz", r)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(RolloutFormatError, match="format"):
        load_rollout(tmp_path / "other.npz")


def test_damaged_rollout_files_are_format_errors(tmp_path: Path):
    """Torn, bit-flipped, pickled or foreign-JSON rollouts: a RolloutFormatError each, never a crash."""
    good = save_rollout(tmp_path / "ep.npz", _rollout()).read_bytes()
    rng = np.random.default_rng(0)
    cases = {"torn": good[: len(good) // 2], "empty": b""}
    for k in range(30):  # bit flips in the compressed members
        flipped = bytearray(good)
        flipped[int(rng.integers(40, len(good) - 40))] ^= 1 << int(rng.integers(8))
        cases[f"flip{k}"] = bytes(flipped)
    for name, blob in cases.items():
        (tmp_path / f"{name}.npz").write_bytes(blob)
        try:
            load_rollout(tmp_path / f"{name}.npz")
        except RolloutFormatError:
            pass  # a flip that only hits padding may still load: that is a correct result
    np.savez(tmp_path / "obj.npz", format=np.array("apr_rollout/1"), hand_joints=np.array([object()]))
    with pytest.raises(RolloutFormatError):
        load_rollout(tmp_path / "obj.npz")
    r = _rollout()
    path = save_rollout(tmp_path / "meta.npz", r)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["meta"] = np.array("[1, 2]")
    np.savez(tmp_path / "meta.npz", **arrays)
    with pytest.raises(RolloutFormatError, match="JSON object"):
        load_rollout(tmp_path / "meta.npz")


def test_cli_prints_and_writes_json(tmp_path: Path):
    path = save_rollout(tmp_path / "ep.npz", _rollout())
    _write_joint_state_bag(tmp_path / "bag", {"left": _trajectory(0, 12), "right": _trajectory(1, 12)})
    out = tmp_path / "scores.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "apr_learning.eval.metrics",
            str(path),
            str(tmp_path / "bag"),
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    printed = json.loads(proc.stdout)
    assert printed == json.loads(out.read_text())
    assert [d["kind"] for d in printed] == ["rollout", "bag"]
    # tol[any-x86]: a JSON round trip of the same float64 score
    assert printed[0]["metrics"]["f1"] == pytest.approx(score_rollout(load_rollout(path))["f1"])
    bad = subprocess.run(
        [sys.executable, "-m", "apr_learning.eval.metrics", str(tmp_path / "nope.npz")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "no such recording" in bad.stderr


def test_skeleton_capture_bag_is_retargeted_like_the_dataset(tmp_path: Path):
    """A raw HandSkeleton capture: scored on the angles the APR dataset builder retargets from it."""
    from apr_learning.dataset.build import build_dataset
    from retarget_helpers import skeleton_bag

    stamps = {s: 1.0 + np.arange(60) / 30.0 for s in ("left", "right")}
    bag = skeleton_bag(tmp_path / "capture", stamps)
    m = score_path(bag)["metrics"]
    assert m["hand_source"] == "retargeted_skeleton"
    ds = build_dataset([bag])
    q = {s: np.concatenate([g.q24 for g in ds.segments if g.side == s]) for s in ("left", "right")}
    for k, v in _expected(q).items():
        # tol[any-x86]: the same float64 retargeting and formulas; rel 1e-9 ≫ reordering
        assert m[k] == pytest.approx(v, rel=1e-9)
    assert m["left_num_samples"] == len(q["left"]) and 0 < m["cpsi"] < 1
