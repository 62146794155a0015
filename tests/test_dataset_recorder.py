"""Bag -> dataset round trip on a bag written by the project's recorder (apr_capture.reference_recorder)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from apr_hand.features import FEATURE_JOINT_INDEX, normalize_joint_angles
from apr_learning.dataset.build import build_dataset
from apr_retarget.palm_frame import palm_frame
from apr_retarget.retarget import retarget
from retarget_helpers import LIVE_RATE, live_skeleton

HELPERS = str(Path(__file__).with_name("retarget_helpers.py"))


def test_recorder_bag_round_trip(spawn, tmp_path: Path) -> None:
    bag = tmp_path / "recorded"
    recorder = [sys.executable, "-m", "apr_capture.reference_recorder", "--out", str(bag)]
    rec = spawn(recorder + ["--max-messages", "120"])
    spawn([sys.executable, HELPERS, "publish"])  # both skeleton topics, frames at 30 Hz stamps
    out = rec.communicate(timeout=90)[0]
    assert rec.returncode == 0, out
    # Frames i % 7 == 4 carry a NaN pose although marked valid: treated as gaps with --drop-nan.
    ds = build_dataset([bag], drop_nan=True)
    assert ds.metadata["counts"]["transitions"] > 40
    assert set(ds.metadata["counts"]) >= {"left", "right"} and ds.metadata["counts"]["left"] > 0
    checked = False
    for k, seg in enumerate(ds.segments):
        i0 = seg.t[0] * LIVE_RATE  # the segment starts on a frame: the wrist reference of its stream
        first_of_stream = all(s.t[0] >= seg.t[0] for s in ds.segments if s.side == seg.side)
        if not first_of_stream:
            continue
        expected = np.stack([live_skeleton(seg.side, x * LIVE_RATE) for x in seg.t])
        ref = palm_frame(live_skeleton(seg.side, round(i0))[None], seg.side)[0]
        q = retarget(expected, seg.side, reference=ref)[:, FEATURE_JOINT_INDEX]
        got = ds.transitions[ds.segment == k][:, :18]
        # 30 Hz -> 20 Hz linear interpolation of smooth trajectories: ~1 mrad, ~10 mrad across the
        # dropped frames (interpolated over up to 0.1 s).
        err = np.abs(got - normalize_joint_angles(q[:-1]))
        # tol[any-x86]: interpolation error of smooth trajectories (comment above), not round-off
        assert err.max() < 1.5e-2 and np.median(err) < 2e-3, (err.max(), np.median(err))
        checked = True
    assert checked
