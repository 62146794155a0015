"""piano_sim as a ROS 2 graph member: options as ROS parameters, two graphs side by side in their own
namespaces without crosstalk, /clock in sim time, and the --viewer error path without a display."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys

import numpy as np
import pytest
from apr_sim.env.piano_env import PianoEnv
from apr_sim.serve.sim_messages import KEYS_TOPIC, STATE_QOS
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from sim_nodes_helpers import RosClient, write_policy

from apr_hand import topics

SIM = [sys.executable, "-m", "apr_sim.serve.piano_sim"]
DT = 0.05


def _no_display_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}


def test_viewer_without_a_display_is_a_clear_error():
    res = subprocess.run(
        [*SIM, "--viewer"], env=_no_display_env(), capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 2, res.stdout + res.stderr
    assert "--viewer needs a display" in res.stderr and "DISPLAY" in res.stderr
    assert "xvfb-run" in res.stderr and "--record-video" in res.stderr  # the fixes it names
    # The same through a ROS parameter, with a DISPLAY that does not answer: GLFW's reason is shown.
    env = {**_no_display_env(), "DISPLAY": ":4093"}
    res = subprocess.run(
        [*SIM, "--ros-args", "-p", "viewer:=true"], env=env, capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 2 and "cannot open the display ':4093'" in res.stderr, res.stderr


def test_bad_option_combinations_name_the_fix():
    res = subprocess.run([*SIM, "--audio"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "needs --record-video" in res.stderr, res.stderr


def _summary(out: str) -> dict[str, int]:
    m = re.search(r"played (\d+) steps .* policy_steps=(\d+) prior_steps=(\d+) fallbacks: (.*)", out)
    assert m, out
    res = {"played": int(m[1]), "policy": int(m[2]), "prior": int(m[3])}
    res.update({k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", m[4])})
    return res


@pytest.fixture
def client():
    c = RosClient("graph_watcher", namespace="/")
    yield c
    c.close()


def test_two_sim_graphs_side_by_side_do_not_crosstalk(tmp_path, spawn, client, pianomime_dir):
    """/g1 plays a policy (its own policy_server child); /g2 asks for a server in /g2, where none
    runs, and must not be answered by /g1's. Each one's topics carry only its own sim time."""
    obs_dim = PianoEnv("stan", songs_dir=pianomime_dir).observation_dim
    policy = write_policy(tmp_path / "policy.pt", obs_dim)
    got: dict[str, list] = {}
    for ns in ("/g1", "/g2", "/apr"):
        for topic, kind in (
            (topics.joint_states("right", topics.SIM_HANDS), JointState),
            (KEYS_TOPIC, JointState),
        ):
            name = f"{ns}/{topic}"
            got[name] = []
            client.node.create_subscription(kind, name, got[name].append, STATE_QOS)
    for name in ("/clock", "/g2/clock"):
        got[name] = []
        client.node.create_subscription(Clock, name, got[name].append, STATE_QOS)
    common = ["--songs-dir", str(pianomime_dir), "--realtime"]
    g1 = spawn([*SIM, *common, "--namespace", "/g1", "--policy", str(policy), "--max-steps", "15"])
    g2 = spawn(
        [
            *SIM,
            *common,
            "--ros-args",
            "-r",
            "__ns:=/g2",
            "-p",
            "policy_server:=true",
            "-p",
            "server_wait:=6.0",
        ]
        + ["-p", "max_steps:=30", "-p", "clock_topic:=clock"]
    )
    outs = {}
    for name, proc in (("g1", g1), ("g2", g2)):
        assert client.wait(lambda p=proc: p.poll() is not None, 120), f"{name} did not finish"
        outs[name] = proc.communicate(timeout=10)[0]
        assert proc.returncode == 0, outs[name][-3000:]
    client.wait(lambda: False, 0.5)  # the last messages in flight
    s1, s2 = _summary(outs["g1"]), _summary(outs["g2"])
    assert s1["played"] == 15 and s1["policy"] == 15, outs["g1"][-2000:]
    assert s2["played"] == 30 and s2["policy"] == 0 and s2["no_server"] == 30, outs["g2"][-2000:]
    assert "policy server not available" in outs["g2"] and "topics under /g2" in outs["g2"]
    assert "topics under /g1" in outs["g1"]
    for ns, steps in (("/g1", 15), ("/g2", 30)):
        for topic in (topics.joint_states("right", topics.SIM_HANDS), KEYS_TOPIC):
            stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in got[f"{ns}/{topic}"]]
            assert stamps, f"nothing on {ns}/{topic}"
            # tol[any-x86]: integer-ns stamps of k·50 ms; rel 1e-6 ≫ their quantisation
            assert max(stamps) == pytest.approx(steps * DT), (ns, topic, max(stamps))
    assert (
        not got[topics.absolute(KEYS_TOPIC)]
        and not got[topics.absolute(topics.joint_states("right", topics.SIM_HANDS))]
    )
    # Sim time: /clock is g1's alone (g2 moved its clock under /g2), 50 ms a step from 0.
    for name, steps in (("/clock", 15), ("/g2/clock", 30)):
        t = np.array([c.clock.sec + 1e-9 * c.clock.nanosec for c in got[name]])
        # tol[any-x86]: integer-ns stamps of k·50 ms; rel 1e-6 ≫ their quantisation
        assert t.size >= steps // 2 and t.max() == pytest.approx(steps * DT), (name, t)
        # tol[any-x86]: integer-ns stamps: whole steps to ~1e-8 ≪ 1e-6
        np.testing.assert_allclose(np.diff(t) / DT, np.round(np.diff(t) / DT), atol=1e-6)


def test_viewer_opens_and_runs_in_real_time_on_a_virtual_display(pianomime_dir):
    """MuJoCo's passive viewer on Xvfb (the path a desktop takes): it opens, syncs every step, and
    the run takes the song's own time."""
    import shutil

    from conftest import skip_unless_ci

    if shutil.which("xvfb-run") is None:
        skip_unless_ci("xvfb-run not installed (apt-get install xvfb xauth)")
    steps = 30
    cmd = ["xvfb-run", "-a", *SIM, "--songs-dir", str(pianomime_dir), "--viewer", "--max-steps", str(steps)]
    # Own process group: on a timeout, xvfb-run, Xvfb and piano_sim all go (not just xvfb-run).
    proc = subprocess.Popen(cmd, env=_no_display_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)  # fmt: skip
    try:
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, out[-3000:]
    assert "viewer open" in out and "realtime" in out
    m = re.search(r"played (\d+) steps in ([\d.]+) s", out)
    assert m and int(m[1]) == steps, out[-2000:]
    # tol[any-x86]: wall-clock duration ±25 %, not float round-off
    assert float(m[2]) == pytest.approx(steps * DT, rel=0.25), "the viewer runs in real time"
