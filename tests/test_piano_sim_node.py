"""piano_sim ↔ policy_server in separate processes: exact action exchange, 20 Hz topics, fallbacks."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time

import imageio_ffmpeg
import numpy as np
import pytest
from apr_hand.spec import ARM_JOINTS, prefixed
from apr_sim.env.piano_env import PianoEnv  # noqa: E402
from apr_sim.serve import policy_protocol as pp
from apr_sim.serve.policy_server import load_policy
from apr_sim.serve.sim_messages import GOAL_TOPIC, KEY_NAMES, KEYS_TOPIC, STATE_QOS, SUSTAIN_TOPIC
from sensor_msgs.msg import JointState
from sim_nodes_helpers import RosClient, write_policy
from std_msgs.msg import Float32MultiArray

from apr_hand import topics

SIM = [sys.executable, "-m", "apr_sim.serve.piano_sim"]
SERVER = [sys.executable, "-m", "apr_sim.serve.policy_server"]


@pytest.fixture(scope="module")
def stan_env(pianomime_dir):
    return PianoEnv("stan", songs_dir=pianomime_dir)


@pytest.fixture
def client():
    c = RosClient()
    yield c
    c.close()


def _collect(client: RosClient, topic: str, msg_type=JointState) -> list:
    got: list = []
    client.node.create_subscription(msg_type, topic, lambda m: got.append((time.monotonic(), m)), STATE_QOS)
    return got


def _finish(proc: subprocess.Popen, timeout: float = 60) -> str:
    out, _ = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, out
    return out


def _summary(out: str) -> dict[str, int]:
    m = re.search(r"played (\d+) steps .* policy_steps=(\d+) prior_steps=(\d+) fallbacks: (.*)", out)
    assert m, out
    res = {"played": int(m[1]), "policy": int(m[2]), "prior": int(m[3])}
    res.update({k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", m[4])})
    return res


def _drain(client: RosClient, got: list, n: int, timeout: float = 5.0) -> None:
    client.wait(lambda: len(got) >= n, timeout)


def test_child_server_actions_reproduce_the_in_process_rollout(
    tmp_path, spawn, client, stan_env, pianomime_dir
):
    """The published hand states equal a local rollout with the same TorchScript policy, bit for bit."""
    steps = 25
    path = write_policy(tmp_path / "policy.pt", stan_env.observation_dim)
    policy = load_policy(path)
    obs, _ = stan_env.reset(seed=0)
    want = []
    for _ in range(steps):
        obs, *_rest, _info = stan_env.step(policy.act(obs))
        want.append(stan_env.data.qpos[stan_env.index.arm_qpos["right"]].copy())
    # The prior alone ends elsewhere: the comparison can tell a policy run from a prior run.
    stan_env.reset(seed=0)
    for _ in range(steps):
        stan_env.step(np.zeros(47, np.float32))
    prior_end = stan_env.data.qpos[stan_env.index.arm_qpos["right"]].copy()
    # tol[any-x86]: a lower bound: a policy's residuals move the joints by ≫ 1e-4 in 25 steps
    assert np.abs(prior_end - want[-1]).max() > 1e-4

    got = _collect(client, topics.joint_states("right", topics.SIM_HANDS))
    cmd = [*SIM, "--song", "stan", "--songs-dir", str(pianomime_dir), "--policy", str(path)]
    proc = spawn([*cmd, "--max-steps", str(steps)])
    out = _finish(proc)
    _drain(client, got, steps + 1)
    s = _summary(out)
    assert s == {"played": steps, "policy": steps, "prior": 0}, out
    assert "shutting down after 25 actions, 0 rejected requests" in out
    assert got, "no JointState received"
    msgs = [m for _, m in got]
    assert msgs[-1].name == prefixed("right", ARM_JOINTS)
    np.testing.assert_array_equal(np.array(msgs[-1].position), want[-1])
    # Every message received is one of the rollout's states, in order.
    k = 0
    for m in msgs[1:] if len(msgs) == steps + 1 else msgs:
        q = np.array(m.position)
        while k < steps and not np.array_equal(q, want[k]):
            k += 1
        assert k < steps, "a published state is not on the policy rollout"


def test_realtime_topics_at_20hz_and_clean_sigint(spawn, client, pianomime_dir):
    left = _collect(client, topics.joint_states("left", topics.SIM_HANDS))
    keys = _collect(client, KEYS_TOPIC)
    sustain = _collect(client, SUSTAIN_TOPIC)
    goal = _collect(client, GOAL_TOPIC, Float32MultiArray)
    proc = spawn([*SIM, "--song", "stan", "--songs-dir", str(pianomime_dir), "--realtime"])
    assert client.wait(lambda: len(left) >= 45, 40), f"only {len(left)} JointState messages"
    proc.send_signal(signal.SIGINT)
    out = _finish(proc, 15)
    assert _summary(out)["played"] < 537  # stopped by the signal, not by the song's end
    t = np.array([ts for ts, _ in left])
    dt = np.diff(t[5:])  # skip the first few (discovery, first-step warm-up)
    # tol[any-x86]: wall-clock publishing period (±10 ms), not float round-off
    assert np.median(dt) == pytest.approx(0.05, abs=0.01), dt
    rate = (len(t) - 6) / (t[-1] - t[5])
    assert 16 < rate < 24, rate
    m = left[-1][1]
    assert m.name == prefixed("left", ARM_JOINTS) and len(m.position) == len(m.velocity) == 27
    assert np.all(np.isfinite(m.position))
    k = keys[-1][1]
    assert k.name == KEY_NAMES and len(k.position) == len(k.effort) == 88
    assert set(k.effort) <= {0.0, 1.0}
    assert sustain[-1][1].name == ["sustain_pedal"] and 0.0 <= sustain[-1][1].position[0] <= 1.0
    g = np.array([gm.data for _, gm in goal])
    assert g.shape[1] == 89 and set(np.unique(g)) <= {0.0, 1.0}
    assert g[:, :88].sum() > 0, "Stan_1's goal roll has notes in its first seconds"


class RogueServer:
    """A policy 'server' in the test process answering with chosen garbage (or not at all)."""

    def __init__(self, client: RosClient, obs_dim: int) -> None:
        self.client = client
        self.requests = 0
        self.silent_after = 10**9
        self.pub = client.node.create_publisher(Float32MultiArray, pp.ACTION_TOPIC, STATE_QOS)
        client.node.create_subscription(Float32MultiArray, pp.OBSERVATION_TOPIC, self._on_obs, STATE_QOS)
        from apr_sim.serve.policy_server import LATCHED_QOS

        info_pub = client.node.create_publisher(pp.String, pp.INFO_TOPIC, LATCHED_QOS)
        info_pub.publish(pp.PolicyInfo("rogue", obs_dim, 47, {}, "rogue").to_msg())
        self._info_pub = info_pub

    def _on_obs(self, msg: Float32MultiArray) -> None:
        self.requests += 1
        if self.requests > self.silent_after:
            return
        seq = pp.message_seq(msg)
        kind = self.requests % 4
        if kind == 1:
            reply = pp.encode_action(seq, np.zeros(46))  # wrong size
        elif kind == 2:
            reply = pp.encode_action(seq, np.full(47, np.nan))
        elif kind == 3:
            reply = pp.encode_action(seq, np.zeros(47))
            reply.layout.dim[0].label = "junk"  # not the protocol's label
        else:
            reply = pp.encode_action(seq, np.zeros(47))  # a valid (zero) residual
        self.pub.publish(reply)


def test_bad_actions_and_a_silent_server_fall_back_to_the_prior(spawn, client, stan_env, pianomime_dir):
    rogue = RogueServer(client, stan_env.observation_dim)
    rogue.silent_after = 20
    right = _collect(client, topics.joint_states("right", topics.SIM_HANDS))
    steps = 60
    cmd = [*SIM, "--song", "stan", "--songs-dir", str(pianomime_dir), "--policy-server"]
    # A generous timeout: the exact counts below must not depend on how busy the CPUs are.
    proc = spawn([*cmd, "--max-steps", str(steps), "--policy-timeout", "0.3"])
    assert client.wait(lambda: proc.poll() is not None, 60)
    out = _finish(proc)
    client.wait(lambda: len(right) >= steps, 3)
    s = _summary(out)
    assert s["played"] == steps and s["policy"] + s["prior"] == steps
    assert s["policy"] == 5 and s["bad_action"] == 15, out  # requests 4, 8, .. 20 were valid
    assert s["timeout"] >= 1 and s["timeout"] + s.get("backoff", 0) == steps - 20, out
    assert "action must have shape (47,), got (46,)" in out
    assert "non-finite" in out and "labelled 'action'" in out
    assert "did not answer request 21" in out
    assert len(right) >= steps - 5  # the sim kept publishing throughout


def test_killed_server_mid_run_falls_back_and_the_sim_finishes(
    tmp_path, spawn, client, stan_env, pianomime_dir
):
    path = write_policy(tmp_path / "policy.pt", stan_env.observation_dim)
    server = spawn([*SERVER, "--checkpoint", str(path)])
    right = _collect(client, topics.joint_states("right", topics.SIM_HANDS))
    steps = 50
    cmd = [*SIM, "--song", "stan", "--songs-dir", str(pianomime_dir), "--policy-server", "--realtime"]
    proc = spawn([*cmd, "--max-steps", str(steps), "--policy-timeout", "0.05"])
    assert client.wait(lambda: len(right) >= 15, 60), "sim never published"
    server.kill()
    server.wait()
    out = _finish(proc)
    s = _summary(out)
    assert s["played"] == steps and s["policy"] >= 10 and s["prior"] >= 15, out
    assert s.get("timeout", 0) + s.get("no_server", 0) >= 1, out


def test_record_video_with_audio(tmp_path, spawn, pianomime_dir):
    video = tmp_path / "stan.mp4"
    cmd = [*SIM, "--song", "stan", "--songs-dir", str(pianomime_dir), "--max-steps", "12"]
    out = _finish(spawn([*cmd, "--record-video", str(video), "--audio"]), 120)
    assert "13 frames" in out and "without audio" not in out, out
    frames, secs = imageio_ffmpeg.count_frames_and_secs(str(video))
    # tol[any-x86]: container duration, ±0.1 s (encoder padding), not float round-off
    assert frames == 13 and secs == pytest.approx(13 / 20, abs=0.1)
    probe = subprocess.run(
        [imageio_ffmpeg.get_ffmpeg_exe(), "-i", str(video)], capture_output=True, text=True
    )
    assert "Video: h264" in probe.stderr and "Audio: aac" in probe.stderr


def test_unknown_song_is_a_clear_error(spawn, pianomime_dir):
    proc = spawn([*SIM, "--song", "no_such_song", "--songs-dir", str(pianomime_dir), "--max-steps", "1"])
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "no_such_song" in out
