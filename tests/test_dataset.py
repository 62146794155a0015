"""Bags -> reference dataset: round trips (skeleton and JointState bags) and every bad-input error."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from apr_hand.features import FEATURE_JOINT_INDEX, FEATURE_VERSION, hand_features, normalize_joint_angles
from apr_hand.spec import HAND_JOINTS, prefixed
from apr_learning.dataset.bag_reader import (
    BagOpenError,
    EmptyBagError,
    MissingJointsError,
    NaNFrameError,
    TopicNotFoundError,
    TruncatedBagError,
    WrongMessageTypeError,
    bag_typestore,
)
from apr_learning.dataset.build import (
    ReferenceDatasetError,
    build_dataset,
    load_reference,
    main,
    save_dataset,
)
from apr_retarget.retarget import retarget
from retarget_helpers import (
    JOINT_STATE_TYPE,
    joint_state_message,
    skeleton_bag,
    smooth_skeleton,
    write_bag,
)

STAMPS_30HZ = {"left": np.arange(90) / 30.0, "right": 0.004 + np.arange(90) / 30.0}


@pytest.fixture(scope="module")
def two_hand_bag(tmp_path_factory) -> Path:
    return skeleton_bag(tmp_path_factory.mktemp("bags") / "two_hands", STAMPS_30HZ)


def test_skeleton_bag_round_trip(two_hand_bag: Path, tmp_path: Path) -> None:
    out, png = tmp_path / "ref.npz", tmp_path / "ref.png"
    assert main([str(two_hand_bag), "-o", str(out), "--plot", str(png)]) == 0
    tr, meta = load_reference(out)
    # 90 frames at 30 Hz span 2.967 s -> 60 samples at 20 Hz -> 59 transitions per hand, pooled.
    assert tr.shape == (118, 82) and tr.dtype == np.float32
    assert meta["counts"] == {"transitions": 118, "left": 59, "right": 59, "segments": 2, "frames": 120,
                              "messages": 180}  # fmt: skip
    assert meta["rate_hz"] == 20.0 and meta["feature_version"] == FEATURE_VERSION
    assert meta["source_bags"] == [str(two_hand_bag)] and meta["content_hash"].startswith("sha256:")
    assert set(meta["topics"]) == {f"{two_hand_bag}:/apr/hands/{s}/skeleton" for s in ("left", "right")}
    assert png.stat().st_size > 10_000
    # Each transition's second half is the next one's first half, within a hand.
    np.testing.assert_array_equal(tr[:58, 41:], tr[1:59, :41])
    # Joint angles at 20 Hz equal the retargeted analytic hand at those times (interpolation error only).
    z = np.load(out)
    for side, h in (("left", 0), ("right", 1)):
        first = tr[z["hand"] == h][:, :18]
        t = STAMPS_30HZ[side][0] + np.arange(59) / 20.0
        pos = np.stack([smooth_skeleton(side, float(x)) for x in t])
        ref = np.stack([smooth_skeleton(side, float(STAMPS_30HZ[side][0]))])
        from apr_retarget.palm_frame import palm_frame

        q = retarget(pos, side, reference=palm_frame(ref, side)[0])
        # tol[any-x86]: 30 → 20 Hz interpolation error of a smooth trajectory (~1 mrad), not round-off
        np.testing.assert_allclose(first, normalize_joint_angles(q[:, FEATURE_JOINT_INDEX]), atol=2e-3)
    # Same input, same hash; the CLI via python -m as well.
    out2 = tmp_path / "ref2.npz"
    run = subprocess.run([sys.executable, "-m", "apr_learning.dataset", str(two_hand_bag), "-o", str(out2)],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert load_reference(out2)[1]["content_hash"] == meta["content_hash"]
    # The storage file itself may be given instead of the bag directory.
    mcap = next(two_hand_bag.glob("*.mcap"))
    assert len(build_dataset([mcap]).transitions) == 118


def test_joint_state_bag_is_read_directly(tmp_path: Path) -> None:
    """JointState topics at exactly 20 Hz: resampling is the identity, features match hand_features."""
    store = bag_typestore()
    rng = np.random.default_rng(0)
    t = 5.0 + np.arange(40) / 20.0
    topics, want = {}, {}
    for side in ("left", "right"):
        q = 0.3 + 0.2 * np.sin(t[:, None] * rng.uniform(0.5, 2.0, 24))
        names = prefixed(side, HAND_JOINTS)[::-1]  # any name order
        msgs = [
            (float(x), joint_state_message(store, float(x), names, qi[::-1]))
            for x, qi in zip(t, q, strict=True)
        ]
        topics[f"/apr/hands/{side}/joint_states"] = (JOINT_STATE_TYPE, msgs)
        want[side] = hand_features(side, q, 0.05)
    bag = write_bag(tmp_path / "js", topics, storage="sqlite3")
    ds = build_dataset([bag])
    assert ds.transitions.shape == (78, 82)
    for h, side in enumerate(("left", "right")):
        got = ds.transitions[ds.hand == h]
        # tol[any-x86] (block): Φ ∈ [-1, 1] in float32: 1e-6 ≈ 8 ulp; the float64 paths differ by ~1e-14
        np.testing.assert_allclose(got[:, :41], want[side][:-1], atol=1e-6)
        np.testing.assert_allclose(got[:, 41:], want[side][1:], atol=1e-6)


def test_gaps_split_segments_and_are_never_bridged(tmp_path: Path) -> None:
    t = np.arange(120) / 30.0
    keep = (t < 1.5) | (t > 2.2)  # 0.7 s of missing messages
    valid = np.ones(int(keep.sum()), bool)
    valid[5:8] = False  # 3 untracked frames (0.13 s): below max_gap, interpolated over
    bag = skeleton_bag(tmp_path / "gap", {"left": t[keep]}, valid={"left": valid})
    ds = build_dataset([bag])
    info = ds.metadata["topics"][f"{bag}:/apr/hands/left/skeleton"]
    assert info["segments"] == 2 and info["invalid"] == 3
    times = [s.t for s in ds.segments]
    assert times[0][-1] < 1.5 and times[1][0] > 2.2
    assert len(ds.transitions) == sum(len(x) - 1 for x in times)
    for k in range(2):  # pairs only inside a segment
        seg = ds.transitions[ds.segment == k]
        np.testing.assert_array_equal(seg[:-1, 41:], seg[1:, :41])
    assert len(build_dataset([bag], max_gap=1.0).segments) == 1  # a larger threshold joins them


def test_missing_or_misspelled_topic_lists_present_topics(two_hand_bag: Path) -> None:
    with pytest.raises(TopicNotFoundError, match=r"Did you mean '/apr/hands/left/skeleton'.*Topics present:"):
        build_dataset([two_hand_bag], topics=["/apr/hands/left/skeletn"])


def test_bag_without_hand_topics(tmp_path: Path) -> None:
    store = bag_typestore()
    msg = store.types["std_msgs/msg/String"](data="hi")
    bag = write_bag(tmp_path / "other", {"/chatter": ("std_msgs/msg/String", [(0.0, msg)])})
    with pytest.raises(TopicNotFoundError, match=r"Topics present: /chatter \[std_msgs/msg/String\]"):
        build_dataset([bag])


def test_wrong_message_type(tmp_path: Path) -> None:
    store = bag_typestore()
    msg = store.types["std_msgs/msg/String"](data="not a hand")
    bag = write_bag(tmp_path / "wrong", {"/apr/hands/left/skeleton": ("std_msgs/msg/String", [(0.0, msg)])})
    with pytest.raises(WrongMessageTypeError, match="std_msgs/msg/String"):
        build_dataset([bag])


def test_joint_state_without_all_joints(tmp_path: Path) -> None:
    store = bag_typestore()
    names = prefixed("right", HAND_JOINTS)[:20]
    msgs = [(i / 20, joint_state_message(store, i / 20, names, np.zeros(20))) for i in range(5)]
    bag = write_bag(tmp_path / "partial", {"/apr/hands/right/joint_states": (JOINT_STATE_TYPE, msgs)})
    with pytest.raises(MissingJointsError, match="rh_THJ4"):
        build_dataset([bag])


def test_empty_bag(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "empty", {"/apr/hands/left/skeleton": ("apr_msgs/msg/HandSkeleton", [])})
    with pytest.raises(EmptyBagError, match="no messages"):
        build_dataset([bag])


def test_truncated_bag(tmp_path: Path, two_hand_bag: Path) -> None:
    import shutil

    bag = tmp_path / "cut"
    shutil.copytree(two_hand_bag, bag)
    data = next(bag.glob("*.mcap"))
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    with pytest.raises(TruncatedBagError, match="interrupted"):
        build_dataset([bag])


def test_not_a_bag(tmp_path: Path) -> None:
    with pytest.raises(BagOpenError, match="no such bag"):
        build_dataset([tmp_path / "nope"])
    (tmp_path / "dir").mkdir()
    with pytest.raises(BagOpenError, match="cannot open"):
        build_dataset([tmp_path / "dir"])


def test_nan_frames_error_or_drop(tmp_path: Path) -> None:
    bag = skeleton_bag(tmp_path / "nan", {"right": np.arange(60) / 30.0}, nan_at={10})
    with pytest.raises(NaNFrameError, match=r"message 10.*--drop-nan"):
        build_dataset([bag])
    ds = build_dataset([bag], drop_nan=True)
    assert ds.metadata["topics"][f"{bag}:/apr/hands/right/skeleton"]["nan_dropped"] == 1
    assert np.isfinite(ds.transitions).all()


def test_cli_reports_errors_with_exit_code(two_hand_bag: Path, tmp_path: Path, capsys) -> None:
    assert main([str(two_hand_bag), "-o", str(tmp_path / "x.npz"), "--topics", "/nope"]) == 2
    assert "TopicNotFoundError" in capsys.readouterr().err


def test_load_reference_rejects_bad_files(tmp_path: Path, two_hand_bag: Path) -> None:
    with pytest.raises(ReferenceDatasetError, match="no such file"):
        load_reference(tmp_path / "missing.npz")
    np.savez(tmp_path / "bad.npz", transitions=np.zeros((3, 41), np.float32), metadata=json.dumps({}))
    with pytest.raises(ReferenceDatasetError, match=r"expected \(N, 82\)"):
        load_reference(tmp_path / "bad.npz")
    ds = build_dataset([two_hand_bag])
    ds.metadata["feature_version"] = "old"
    save_dataset(ds, tmp_path / "old.npz")
    with pytest.raises(ReferenceDatasetError, match="rebuild"):
        load_reference(tmp_path / "old.npz")
