"""Live mirror, real processes: capture_replay (a clip made for the test) → hand_retargeter → hand_mirror,
with a subscriber process on piano/notes and the sim hands. The clip's index fingers press white keys
at known wrist offsets; the keys the mirror sounds must be those under the fingertips at the calibrated
rest pose plus the offsets (forward kinematics of the sim, from the clip), and a hand whose tracking is
lost is held still and never thrown when it comes back far away. SIGINT leaves a valid MIDI file."""

from __future__ import annotations

import json
import re
import signal
import sys
import time
import uuid
from pathlib import Path

import mido
import numpy as np
import pytest
from apr_sim.media.audio import read_wav
from apr_sim.world import piano_geometry as pg
from capture_helpers import output_lines, wait_for_line
from mirror_helpers import (
    Clip,
    Press,
    centred_rest_y,
    expected_keys,
    read_records,
    subscriber_cmd,
    write_clip,
)

REST_X, REST_Z = 0.06, -0.05  # the node's defaults, given explicitly
PITCH = pg.WHITE_KEY_PITCH
MAX_SPEED = 0.5
LOST = (6.3, 7.8)  # the right hand's tracking gap in the clip (s)
RETURN = np.array([0.0, -0.25, 0.02])  # where it comes back: 25 cm toward the high keys, 2 cm up


def _clip() -> Clip:
    presses = [
        Press("left", 3.2, 0.5, 0.0),
        Press("right", 3.9, 0.5, 0.0),
        Press("left", 4.8, 0.5, -2 * PITCH),
        Press("right", 5.5, 0.5, 2 * PITCH),
        Press("left", 6.8, 0.5, -4 * PITCH),  # while the right hand is lost
    ]
    return Clip(presses, duration=9.0, lost={"right": LOST}, return_offset={"right": RETURN})


def _mirror_cmd(tmp: Path, rest_y: dict[str, float], *extra: str) -> list[str]:
    return [
        sys.executable, "-m", "apr_sim.serve.hand_mirror", "--out", str(tmp), "--name", "take",
        "--stats-file", str(tmp / "stats.json"), "--max-forearm-speed", str(MAX_SPEED),
        "--stale-s", "0.5",  # a starved process on 2 shared cores must not read as a lost hand
        "--rest-x", str(REST_X), "--rest-z", str(REST_Z),
        "--left-rest-y", str(rest_y["left"]), "--right-rest-y", str(rest_y["right"]), *extra,
    ]  # fmt: skip


def _stop(proc, sig: int = signal.SIGINT, timeout: float = 30.0) -> str:
    """Signal a process started with ``wait_for_line`` watching it; its whole output once it exited."""
    lines = output_lines(proc)
    proc.send_signal(sig)
    proc.wait(timeout=timeout)
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and not proc.stdout.closed:  # the reader thread reaches EOF
        n = len(lines)
        time.sleep(0.2)
        if len(lines) == n:
            break
    return "\n".join(lines)


def _wait_for_stamp(dump: Path, stamp: float, timeout: float) -> None:
    """Until the subscriber's dump holds a sim-hand state stamped at or after ``stamp`` (a capture
    stamp: the data's clock). ``timeout`` only catches a hang."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        lines = dump.read_text().splitlines() if dump.exists() else []
        for line in reversed(lines[-200:]):
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:  # the line being written
                continue
            if rec["kind"] in ("left", "right") and rec["stamp"] >= stamp:
                return
        time.sleep(0.2)
    raise AssertionError(f"no sim-hand state stamped >= {stamp:.3f} within {timeout} s")


def _note_ons(records: list[dict]) -> list[tuple[float, int, int]]:
    """(stamp, key, MIDI pitch) of every note-on on piano/notes, in order."""
    out = []
    for r in records:
        if r["kind"] != "notes":
            continue
        for name, pitch, vel in zip(r["name"], r["position"], r["velocity"], strict=True):
            if vel > 0:
                out.append((r["stamp"], int(name.removeprefix("key_")), int(pitch)))
    return out


@pytest.mark.parametrize(("retarget", "executor"), [("node", "single"), ("inline", "events")])
def test_replayed_presses_sound_the_clips_keys_and_lost_tracking_holds(spawn, tmp_path, retarget, executor):
    """retarget:=inline (the StreamRetargeter in the mirror's process) on rclpy's EventsExecutor
    plays the same notes as the hand_retargeter node on the default executor: every assertion below
    holds for both."""
    clip = _clip()
    capture = write_clip(tmp_path / "presses.jsonl", clip)
    rest_y = {s: centred_rest_y(s, REST_X, REST_Z) for s in ("left", "right")}
    rest = {s: np.array([REST_X, rest_y[s], REST_Z]) for s in rest_y}
    want = expected_keys(clip, rest)
    assert len({k for _, k in want}) == 5, want  # five distinct keys: a wrong offset cannot pass

    # A namespace of its own: endpoints of earlier tests' nodes may linger in discovery under /apr.
    ns = ["--namespace", f"/t{uuid.uuid4().hex[:10]}"]
    # pace:=input: the sim follows the clip's stamps, so a busy machine plays the same notes (real time
    # is bench/mirror_latency.py's to measure)
    sound = ["--audio", "live", "--audio-driver", "file"]
    mirror = spawn(_mirror_cmd(
        tmp_path, rest_y, *sound, "--pace", "input", "--retarget", retarget, "--executor", executor, *ns
    ))  # fmt: skip
    # a deep queue: a starved retargeter falls behind the replay but drops no frame
    retargeter = None
    if retarget == "node":
        retargeter = spawn(
            [sys.executable, "-m", "apr_retarget.hand_retargeter", "--queue-depth", "1000", *ns]
        )
    dump = tmp_path / "got.jsonl"
    sub = spawn(subscriber_cmd(dump, ns[1], 90))
    wait_for_line(sub, "READY", timeout=60)
    if retargeter is not None:
        for side in ("left", "right"):
            wait_for_line(mirror, f"found a publisher on {ns[1]}/hands/{side}/joint_states", timeout=60)
    else:  # its skeleton subscriptions exist: the replay waits for a subscriber on each topic
        wait_for_line(mirror, "mirror up:", timeout=60)
    replay = spawn([sys.executable, "-m", "apr_capture.capture_replay", "--input", str(capture), *ns])
    out = replay.communicate(timeout=120)[0]  # a bound far above the clip's 9 s: catches a hang only
    assert replay.returncode == 0, out
    last_stamp = float(re.search(r"the last stamped ([0-9.]+)", out).group(1))
    _wait_for_stamp(dump, last_stamp - 0.1, timeout=120)  # the mirror's clock has reached the clip's end
    log = _stop(mirror, signal.SIGINT)  # a real Ctrl-C
    assert mirror.returncode == 0, log
    sub.send_signal(signal.SIGINT)
    sub.wait(timeout=20)
    if retargeter is not None:
        retargeter.send_signal(signal.SIGINT)
        retargeter.wait(timeout=20)

    # The calibration, the loss and the return are said in words.
    assert "calibrated: heading" in log, log
    assert log.count("right hand lost: tracking lost (skeleton not tracked): holding it where it") == 1, log
    assert log.count("right hand tracked: following it") >= 2, log  # at start and after the gap
    assert "left hand lost: tracking lost" not in log, log  # the left hand was tracked throughout

    # The notes on piano/notes: the clip's keys, in the clip's order, each released again.
    records = read_records(dump)
    ons = _note_ons(records)
    assert [k for _, k, _ in ons] == [k for _, k in want], (ons, want)
    assert all(p == k + pg.LOWEST_MIDI for _, k, p in ons)
    offs = sum(v == 0 for r in records if r["kind"] == "notes" for v in r["velocity"])
    assert offs == len(want)

    # The MIDI file left by Ctrl-C is complete and holds the same notes.
    midi = mido.MidiFile(str(tmp_path / "take.mid"))
    pitches = [m.note for m in midi if m.type == "note_on" and m.velocity > 0]
    assert pitches == [k + pg.LOWEST_MIDI for _, k in want]
    t, first = 0.0, None
    for m in midi:  # the file starts at the calibration (0.5 s of rest into the clip), not at start-up
        t += m.time
        if first is None and m.type == "note_on" and m.velocity > 0:
            first = t
    assert 0.5 < first < clip.presses[0].start, first
    # Live sound (fluidsynth's file driver stands in for the audio device): not silent.
    samples, rate = read_wav(tmp_path / "take.live.wav")
    # tol[any-x86]: notes rendered by fluidsynth are ~1e-2 RMS; silence is exactly 0
    assert rate > 0 and samples.shape[0] > rate and float(np.sqrt(np.mean(samples**2))) > 1e-4

    # Held while lost: around the left's press during the gap the right hand does not move.
    right = [r for r in records if r["kind"] == "right"]
    t_l2 = ons[-1][0]  # its stamp is the capture time of the newest frame applied (the left's)
    held = np.array([r["position"] for r in right if abs(r["stamp"] - t_l2) < 0.35])
    assert len(held) >= 10, len(held)
    # tol[any-x86]: physical: a held slide sits on its frozen target (sub-mm), a moving one goes cm
    assert np.ptp(held[:, :3], axis=0).max() < 1e-3 and np.ptp(held[:, 3:], axis=0).max() < 0.02
    # Found again 25 cm away: it glides there at the speed limit, it is not thrown.
    after = [r for r in right if r["stamp"] > t_l2 + 0.5]
    ty_speed = np.abs([r["velocity"][1] for r in after])
    assert ty_speed.max() < 1.5 * MAX_SPEED, ty_speed.max()
    assert abs(after[-1]["position"][1] - (rest_y["right"] + 2 * PITCH - RETURN[1])) < 0.01

    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["holds"]["right"] >= 1 and stats["calibrated"] and stats["notes"] == len(want)
    assert stats["late_resyncs"] == 0, stats  # paced by the input: no sim time dropped, however busy


def test_without_an_audio_device_it_says_so_and_sigterm_leaves_a_valid_midi(spawn, tmp_path):
    """audio:=live where no device can open: a clear error, the WAV route instead; SIGTERM is clean."""
    if Path("/dev/snd").is_dir() and any(Path("/dev/snd").glob("pcm*")):
        pytest.skip("this machine has an ALSA sound device: alsa would open it")
    rest_y = {"left": 0.0, "right": 0.0}
    ns = f"/t{uuid.uuid4().hex[:10]}"  # nothing publishes there
    mirror = spawn(
        _mirror_cmd(tmp_path, rest_y, "--audio", "live", "--audio-driver", "alsa", "--namespace", ns)
    )
    wait_for_line(mirror, "waiting for:", timeout=60)
    log = _stop(mirror, signal.SIGTERM)
    assert mirror.returncode == 0, log
    assert "no live sound: fluidsynth -a alsa exited at start" in log and "audio:=wav" in log, log
    assert f"no publisher on {ns}/hands/left/joint_states" in log, log  # it says what it waits for
    midi = mido.MidiFile(str(tmp_path / "take.mid"))  # valid, and empty: nothing was played
    assert not [m for m in midi if m.type == "note_on"]


def test_viewer_without_a_display_names_the_fix(spawn, tmp_path):
    cmd = _mirror_cmd(tmp_path, {"left": 0.0, "right": 0.0}, "--viewer")
    proc = spawn(cmd, env={"DISPLAY": "", "WAYLAND_DISPLAY": ""})
    out = proc.communicate(timeout=60)[0]
    assert proc.returncode == 2, out
    assert "needs a display" in out and "xvfb-run -a hand_mirror --viewer" in out and "Foxglove" in out, out


def test_bad_parameters_are_named(spawn, tmp_path):
    bad = ["--heading", "north", "--scale", "0.0", "--retarget", "elsewhere", "--executor", "many"]
    proc = spawn(_mirror_cmd(tmp_path, {"left": 0.0, "right": 0.9}, *bad))
    out = proc.communicate(timeout=60)[0]
    assert proc.returncode == 2, out
    assert "heading must be one of ('hands', 'frame'), got 'north'" in out and "scale must be > 0" in out
    assert "retarget must be one of ('node', 'inline'), got 'elsewhere'" in out, out
    assert "executor must be one of ('single', 'events'), got 'many'" in out, out
    assert "right_rest_y must be within the forearm slide's range [-0.65, 0.65] m, got 0.9" in out, out
    # The ranges are those of the chosen slides: PianoMime's height slide ends 4 cm below the mount.
    proc = spawn(_mirror_cmd(tmp_path, {"left": 0.0, "right": 0.0}, "--forearm-slides", "pianomime"))
    out = proc.communicate(timeout=60)[0]
    assert proc.returncode == 2, out
    assert "rest_z must be within the forearm slide's range [-0.04, 0] m, got -0.05" in out, out
    proc = spawn(_mirror_cmd(tmp_path, {"left": 0.0, "right": 0.0}, "--forearm-slides", "narrow"))
    out = proc.communicate(timeout=60)[0]
    assert proc.returncode == 2, out
    assert "forearm_slides must be one of ('pianomime', 'wide'), got 'narrow'" in out, out


def test_console_script_and_module_list_the_parameters():
    import shutil
    import subprocess

    for cmd in (["hand_mirror"], [sys.executable, "-m", "apr_sim.serve.hand_mirror"]):
        assert shutil.which(cmd[0]), f"{cmd[0]} is not installed: run `make install`"
        res = subprocess.run([*cmd, "--help"], capture_output=True, text=True, timeout=60)
        assert res.returncode == 0, res.stderr
        for flag in ("--scale", "--audio", "--rest-z", "--viewer", "--namespace"):
            assert flag in res.stdout, res.stdout


def test_recalibration_by_enter_in_the_terminal_and_by_the_topic(spawn, tmp_path):
    """Enter on the mirror's terminal (a pty here) and a std_msgs/Empty on mirror/calibrate both retake it."""
    import os
    import pty
    import select

    ns = f"/t{uuid.uuid4().hex[:10]}"
    cmd = _mirror_cmd(tmp_path, {"left": 0.0, "right": 0.0}, "--audio", "off", "--namespace", ns)
    pid, fd = pty.fork()
    if pid == 0:  # the child: the mirror on the pty's terminal
        os.execvp(cmd[0], cmd)
    out = b""

    def read_until(needle: bytes, timeout: float) -> None:
        nonlocal out
        deadline = time.monotonic() + timeout
        while needle not in out and time.monotonic() < deadline:
            if select.select([fd], [], [], 0.1)[0]:
                try:
                    out += os.read(fd, 65536)
                except OSError:  # the child closed the terminal
                    break
        assert needle in out, out.decode(errors="replace")

    try:
        read_until(b"mirror up", 60)
        os.write(fd, b"\n")
        read_until(b"recalibrating (Enter)", 20)
        publisher = (
            "import sys, time, rclpy; from std_msgs.msg import Empty; rclpy.init(); "
            "n = rclpy.create_node('calibrate_pub'); p = n.create_publisher(Empty, sys.argv[1], 10); "
            "t = time.monotonic() + 30\n"
            "while p.get_subscription_count() == 0 and time.monotonic() < t: time.sleep(0.05)\n"
            "p.publish(Empty()); time.sleep(1.0); sys.exit(0 if time.monotonic() < t else 1)"
        )
        pub = spawn([sys.executable, "-c", publisher, f"{ns}/mirror/calibrate"])
        assert pub.wait(timeout=60) == 0, pub.stdout.read()
        read_until(b"recalibrating (mirror/calibrate)", 20)
    finally:  # stop exactly the process this test forked: SIGINT, then SIGKILL after 20 s
        os.kill(pid, signal.SIGINT)
        status, deadline = None, time.monotonic() + 20
        while status is None and time.monotonic() < deadline:
            done, code = os.waitpid(pid, os.WNOHANG)
            status = code if done else None
            time.sleep(0.05)
        if status is None:
            os.kill(pid, signal.SIGKILL)
            status = os.waitpid(pid, 0)[1]
        os.close(fd)
    assert os.waitstatus_to_exitcode(status) == 0, out.decode(errors="replace")


def test_one_command_script_starts_the_graph_and_stops_all_of_it(spawn, tmp_path):
    """scripts/mirror.sh: the launch file's four nodes from the venv; when the mirror ends, all end."""
    import os

    script = Path(__file__).resolve().parents[1] / "scripts" / "mirror.sh"
    ns = f"/t{uuid.uuid4().hex[:10]}"
    proc = spawn(
        ["bash", str(script), "--max-seconds", "4", "--audio", "off", "--out", str(tmp_path)],
        env={"BRIDGE_ARGS": "--port 0 --udp-port 0", "NAMESPACE": ns},
        start_new_session=True,  # its own process group: checked empty below
    )
    out = proc.communicate(timeout=90)[0]
    assert proc.returncode == 0, out
    for side in ("left", "right"):  # the bridge's and the retargeter's topics, all in the namespace
        for kind in ("skeleton", "joint_states"):
            assert f"found a publisher on {ns}/hands/{side}/{kind}" in out, out
    for node in ("quest_bridge", "hand_markers", "hand_retargeter", "hand_mirror"):
        assert f"[{ns[1:]}.{node}]" in out, (node, out)
    assert "stopped:" in out and "retargeted {" in out and "published 0 marker arrays" in out, out
    time.sleep(0.5)
    try:
        os.killpg(proc.pid, 0)
        alive = True
    except ProcessLookupError:
        alive = False
    if alive:  # stop what the script left behind (its own process group only), then fail
        os.killpg(proc.pid, signal.SIGKILL)
    assert not alive, "a node of the script outlived it"
