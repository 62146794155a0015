"""Live: skeleton publisher process -> hand_retargeter process -> subscriber process."""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

import numpy as np
from apr_hand.limits import hand_joint_limits
from apr_hand.spec import HAND_JOINTS, prefixed
from retarget_helpers import LIVE_FRAMES, live_invalid, live_pose

HELPERS = str(Path(__file__).with_name("retarget_helpers.py"))
J = {n: i for i, n in enumerate(HAND_JOINTS)}


def test_live_retargeting_publishes_the_right_angles(spawn, tmp_path: Path) -> None:
    out = tmp_path / "joint_states.json"
    node = spawn(
        [
            sys.executable,
            "-m",
            "apr_retarget.hand_retargeter",
            "--ros-args",
            "-p",
            "wrist_reference:=palm_down",
        ]
    )
    sub = spawn([sys.executable, HELPERS, "subscribe", str(out)])
    spawn([sys.executable, HELPERS, "publish"])
    deadline = time.monotonic() + 90
    while sub.poll() is None:  # watch the processes; the subscriber exits once it has its frames
        assert node.poll() is None, f"hand_retargeter died: {node.stdout.read()}"
        assert time.monotonic() < deadline, "no joint states within 90 s"
        time.sleep(0.1)
    assert sub.returncode == 0, sub.stdout.read()
    got = json.loads(out.read_text())
    for side in ("left", "right"):
        assert len(got[side]) >= 40
        limited = 0
        for stamp, (names, position, frame_id, effort) in got[side].items():
            i = int(stamp)
            assert 0 <= i < LIVE_FRAMES and not live_invalid(i), f"invalid frame {i} was published"
            assert names == prefixed(side, HAND_JOINTS) and frame_id == "tracking"
            q, pose = np.array(position), live_pose(i)
            for k, finger in enumerate(("FF", "MF", "RF", "LF")):
                # tol[any-x86]: float64 geometry of an analytic hand: angle recovery ~1e-12 ≪ 1e-6
                np.testing.assert_allclose(
                    q[[J[finger + j] for j in ("J3", "J2", "J1")]], pose.flexion[k], atol=1e-6
                )
            lim = hand_joint_limits(side)[[J["WRJ2"], J["WRJ1"]]]
            unclamped = 0.8 * pose.wrist[:2]
            want = np.clip(unclamped, lim[:, 0], lim[:, 1])  # attenuated, clamped to the MJCF
            # tol[any-x86]: float64 geometry of an analytic hand: angle recovery ~1e-12 ≪ 1e-6
            np.testing.assert_allclose(q[[J["WRJ2"], J["WRJ1"]]], want, atol=1e-6)
            # effort: the wrist joints the clamp held, -1 at the lower limit, +1 at the upper
            # (away from the limit by more than the recovery error: the frames sit well inside or past)
            at = np.where(
                unclamped < lim[:, 0] - 1e-4, -1.0, np.where(unclamped > lim[:, 1] + 1e-4, 1.0, 0.0)
            )
            inside = (unclamped > lim[:, 0] + 1e-4) & (unclamped < lim[:, 1] - 1e-4)
            got_at = np.array(effort)[[J["WRJ2"], J["WRJ1"]]]
            assert len(effort) == len(HAND_JOINTS) and set(effort) <= {-1.0, 0.0, 1.0}
            np.testing.assert_array_equal(got_at[at != 0], at[at != 0])
            assert not got_at[inside].any()
            assert effort[J["LFJ5"]] == 0 and effort[J["FFJ4"]] == 0  # not driven: never flagged
            limited += int((at != 0).any())
        assert limited, f"no {side} frame drives the wrist past a limit: the effort check was vacuous"
    node.send_signal(signal.SIGINT)
    log = node.communicate(timeout=20)[0]
    assert node.returncode == 0, log
    assert "skipped invalid" in log


def test_bad_parameters_exit_2_naming_the_choices(spawn) -> None:
    for args, said in (
        (["--ros-args", "-p", "thumb_split:=halves"], "least_strain"),
        (["--wrist-reference", "nope"], "palm_down"),
    ):
        proc = spawn([sys.executable, "-m", "apr_retarget.hand_retargeter", *args])
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 2, out
        assert "hand_retargeter: error:" in out and said in out and "Traceback" not in out
