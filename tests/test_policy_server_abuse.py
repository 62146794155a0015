"""policy_server under bad messages and floods (real processes), its --sha256 pin, and piano_sim's
fallback to the IK prior for every step the server rejects."""

from __future__ import annotations

import re
import signal
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import torch
from apr_sim.serve import policy_protocol as pp
from apr_sim.serve.policy_artifact import sha256_of
from apr_sim.serve.policy_server import (
    LATCHED_QOS,
    POLICY_ERROR,
    REQUEST_QOS,
    PolicyLoadError,
    handle_request,
    load_policy,
    request_limiter,
)
from sim_nodes_helpers import LinearPolicy, RosClient, write_policy
from std_msgs.msg import Float32MultiArray, String

OBS_DIM = 12
SERVER = [sys.executable, "-m", "apr_sim.serve.policy_server"]
SIM = [sys.executable, "-m", "apr_sim.serve.piano_sim"]


# ---------------------------------------------------------------- pure parts
def test_rate_limiter_holds_the_rate_and_recovers():
    lim = request_limiter(20.0)  # burst 2
    flood = [lim.allow(k * 1e-4) for k in range(10_000)]  # 10 kHz for 1 s
    assert 20 <= sum(flood) <= 20 + 2 + 1
    assert lim.allow(2.0) and lim.allow(2.0) and not lim.allow(2.0)  # refilled to the burst only
    assert request_limiter(0.0) is None  # 0: no limit


class ThrowingPolicy(torch.nn.Module):
    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if obs.sum() > 0:
            raise RuntimeError("boom")
        return torch.zeros(47)


def test_each_bad_request_gets_a_reply_and_a_kind(tmp_path):
    pol = load_policy(write_policy(tmp_path / "p.pt", OBS_DIM))
    good = np.zeros(OBS_DIM, np.float32)
    no_layout = Float32MultiArray(data=[1.0, 2.0])
    cases = {
        "wrong_size": pp.encode_observation(1, np.zeros(OBS_DIM + 1)),
        "non_finite": pp.encode_observation(2, np.r_[good[:-1], np.nan]),
        "bad_label": no_layout,
    }
    for kind, msg in cases.items():
        reply, got, error = handle_request(pol, msg)
        assert got == kind and error
        with pytest.raises(pp.ServerRejectedError):
            pp.decode_action(reply)
    inf = pp.encode_observation(3, np.r_[good[:-1], np.inf])
    assert handle_request(pol, inf)[1] == "non_finite"
    huge = pp.encode_observation(4, np.zeros(500_000))
    assert handle_request(pol, huge)[1] == "wrong_size"
    reply, kind, _ = handle_request(pol, pp.encode_observation(5, good))
    assert kind is None and pp.decode_action(reply).shape == (47,)

    path = tmp_path / "throws.pt"
    scripted = torch.jit.script(ThrowingPolicy())
    torch.jit.save(scripted, str(path), _extra_files={"metadata.json": f'{{"obs_dim": {OBS_DIM}}}'})
    pol = load_policy(path)
    assert handle_request(pol, pp.encode_observation(6, good + 1))[1] == POLICY_ERROR
    assert handle_request(pol, pp.encode_observation(7, good))[1] is None


def test_sha256_pin(tmp_path):
    path = write_policy(tmp_path / "p.pt", OBS_DIM)
    digest = sha256_of(path.read_bytes())
    assert load_policy(path, sha256=digest.upper()).obs_dim == OBS_DIM
    with pytest.raises(PolicyLoadError, match="not the pinned"):
        load_policy(path, sha256="0" * 64)
    with pytest.raises(PolicyLoadError, match="64 hex digits"):
        load_policy(path, sha256="abc")
    pt2 = tmp_path / "p.pt2"  # the torch.export format loads from the pinned bytes too
    program = torch.export.export(BatchLinear(), (torch.zeros(2, OBS_DIM),),
                                  dynamic_shapes=({0: torch.export.Dim("b", min=1)},))  # fmt: skip
    torch.export.save(program, str(pt2), extra_files={"metadata.json": f'{{"obs_dim": {OBS_DIM}}}'})
    pol = load_policy(pt2, sha256=sha256_of(pt2.read_bytes()))
    assert pol.act(np.ones(OBS_DIM, np.float32)).shape == (47,)


class BatchLinear(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.lin = torch.nn.Linear(OBS_DIM, 47)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.lin(obs))


# ---------------------------------------------------------------- the server, in its own process
def _rss_kib(pid: int) -> int:
    text = Path(f"/proc/{pid}/status").read_text()
    return int(re.search(r"VmRSS:\s+(\d+)", text)[1])


def _counts(out: str) -> tuple[int, int, Counter]:
    m = re.search(r"shutting down after (\d+) actions, (\d+) rejected requests \((.*)\)", out)
    assert m, out[-3000:]
    return int(m[1]), int(m[2]), Counter({k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", m[3])})


def test_server_rejects_counts_and_survives_a_flood(tmp_path, spawn):
    path = write_policy(tmp_path / "p.pt", OBS_DIM)
    wrong = spawn([*SERVER, "--checkpoint", str(path), "--sha256", "f" * 64])
    out, _ = wrong.communicate(timeout=30)
    assert wrong.returncode == 2 and "not the pinned" in out, out

    pin = sha256_of(path.read_bytes())
    server = spawn([*SERVER, "--checkpoint", str(path), "--sha256", pin, "--max-rate", "20",
                    "--stats-period", "0.5"])  # fmt: skip
    client = RosClient("abuse_client")
    try:
        node = client.node
        replies: dict[int, Float32MultiArray] = {}
        infos: list[String] = []
        pub = node.create_publisher(Float32MultiArray, pp.OBSERVATION_TOPIC, REQUEST_QOS)
        node.create_subscription(
            Float32MultiArray, pp.ACTION_TOPIC, lambda m: replies.update({m.layout.data_offset: m}),
            REQUEST_QOS,
        )  # fmt: skip
        node.create_subscription(String, pp.INFO_TOPIC, infos.append, LATCHED_QOS)
        assert client.wait(lambda: bool(infos) and pub.get_subscription_count() > 0, 30), "no server"

        def ask(seq: int, obs) -> Float32MultiArray:
            """One paced request (below the rate) and its reply."""
            pub.publish(pp.encode_observation(seq, obs))
            assert client.wait(lambda: seq in replies, 10), f"no reply to {seq}"
            time.sleep(0.06)
            return replies[seq]

        good = np.random.default_rng(3).normal(size=OBS_DIM).astype(np.float32)
        want = LinearPolicy(OBS_DIM)(torch.as_tensor(good)).detach().numpy()
        # tol[same-machine]: rtol only (atol 0) on float32 outputs that may be near 0: same kernels
        np.testing.assert_allclose(pp.decode_action(ask(1, good)), want, rtol=1e-5)
        bad = {
            10: (np.zeros(OBS_DIM - 1), "obs_dim=12"),
            11: (np.zeros(OBS_DIM + 5), "obs_dim=12"),
            12: (np.zeros(200_000), "obs_dim=12"),  # 800 kB: rejected before any copy
            13: (np.r_[good[:-1], np.nan], "non-finite"),
            14: (np.full(OBS_DIM, np.inf), "non-finite"),
            15: (np.r_[-np.inf, good[1:]], "non-finite"),
        }
        for seq, (obs, match) in bad.items():
            with pytest.raises(pp.ServerRejectedError, match=match):
                pp.decode_action(ask(seq, obs))

        rss_before = _rss_kib(server.pid)
        t0 = time.monotonic()
        flood = range(1000, 1600)
        for seq in flood:  # as fast as this process can publish: far above 20 Hz
            pub.publish(pp.encode_observation(seq, good))
        client.wait(lambda: False, 1.0)  # collect the replies
        elapsed = time.monotonic() - t0
        got = [replies[s] for s in flood if s in replies]
        limited = sum(1 for m in got if "RateLimitedError" in m.layout.dim[0].label)
        answered = sum(1 for m in got if m.layout.dim[0].label == pp.ACTION_LABEL)
        assert limited >= 10, (limited, answered, len(got))
        assert answered <= 20 * elapsed + 2 + 2, (answered, elapsed)  # the rate (+ burst, + slack)
        assert server.poll() is None, "the flood took the server down"
        assert _rss_kib(server.pid) - rss_before < 50_000, "the flood grew the server's memory"

        time.sleep(0.5)  # the bucket refills: the next paced request is served normally
        # tol[same-machine]: rtol only (atol 0) on float32 outputs that may be near 0: same kernels
        np.testing.assert_allclose(pp.decode_action(ask(2, good)), want, rtol=1e-5)
    finally:
        client.close()
    server.send_signal(signal.SIGINT)
    out, _ = server.communicate(timeout=15)
    assert server.returncode == 0, out[-3000:]
    served, errors, counts = _counts(out)
    assert counts["wrong_size"] == 3 and counts["non_finite"] == 3, counts
    assert counts["rate_limited"] >= limited and errors == sum(counts.values())
    assert served >= 2 + answered
    assert re.search(r"rejected \d+ requests: .*rate_limited=\d+", out), "no periodic counts logged"


def test_piano_sim_plays_the_prior_for_rejected_steps_and_says_so(tmp_path, spawn, pianomime_dir):
    """A server limited to 2 requests/s: piano_sim (as fast as it can) gets error replies for most
    steps, plays the IK prior for exactly those, logs why, and finishes; both count the same steps."""
    from apr_sim.env.piano_env import PianoEnv

    obs_dim = PianoEnv("stan", songs_dir=pianomime_dir).observation_dim
    path = write_policy(tmp_path / "policy.pt", obs_dim)
    server = spawn([*SERVER, "--checkpoint", str(path), "--max-rate", "2"])
    steps = 30
    cmd = [*SIM, "--song", "stan", "--songs-dir", str(pianomime_dir), "--policy-server",
           "--max-steps", str(steps), "--policy-timeout", "2.0"]  # fmt: skip
    sim = spawn(cmd)
    out, _ = sim.communicate(timeout=120)
    assert sim.returncode == 0, out[-3000:]
    m = re.search(r"played (\d+) steps .* policy_steps=(\d+) prior_steps=(\d+) fallbacks: (.*)", out)
    assert m, out[-3000:]
    played, policy_steps, prior_steps = int(m[1]), int(m[2]), int(m[3])
    fallbacks = Counter({k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", m[4])})
    assert played == steps and policy_steps + prior_steps == steps
    assert policy_steps >= 1 and fallbacks["bad_action"] >= steps // 2, out[-3000:]
    assert "RateLimitedError" in out and "playing the IK prior" in out
    assert server.poll() is None, "the server went down"
    server.send_signal(signal.SIGINT)
    sout, _ = server.communicate(timeout=15)
    served, _, counts = _counts(sout)
    assert counts["rate_limited"] == fallbacks["bad_action"] and served == policy_steps, (counts, out[-2000:])


def test_piano_sim_passes_the_pin_to_its_child_server(tmp_path, spawn, pianomime_dir):
    """--policy-sha256 of another file: the child server refuses to load, piano_sim says so and plays
    the IK prior for every step (it does not stop)."""
    path = write_policy(tmp_path / "policy.pt", 12)
    cmd = [*SIM, "--song", "stan", "--songs-dir", str(pianomime_dir), "--policy", str(path),
           "--policy-sha256", "0" * 64, "--max-steps", "3", "--server-wait", "30"]  # fmt: skip
    sim = spawn(cmd)
    out, _ = sim.communicate(timeout=120)
    assert sim.returncode == 0, out[-3000:]
    assert "not the pinned" in out and "exited with code 2" in out, out[-3000:]
    assert re.search(r"played 3 steps .* policy_steps=0 prior_steps=3", out), out[-3000:]
