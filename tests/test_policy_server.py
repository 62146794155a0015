"""Tests for apr_sim.serve.policy_protocol and the policy_server node (real rclpy, separate process)."""

from __future__ import annotations

import signal
import sys

import numpy as np
import pytest
import torch
from apr_sim.serve import policy_protocol as pp
from apr_sim.serve.policy_server import (
    LATCHED_QOS,
    REQUEST_QOS,
    PolicyLoadError,
    extra_file_names,
    load_policy,
    serve_request,
)
from sim_nodes_helpers import LinearPolicy, RosClient, wait_for, write_policy
from std_msgs.msg import Float32MultiArray, String

OBS_DIM = 12


# ---------------------------------------------------------------- protocol (pure)
def test_observation_round_trip_and_seq_wraps():
    obs = np.arange(OBS_DIM, dtype=np.float32) / 7
    msg = pp.encode_observation(2**32 + 5, obs)
    assert pp.message_seq(msg) == 5
    np.testing.assert_array_equal(pp.decode_observation(msg, OBS_DIM), obs)
    with pytest.raises(pp.ProtocolError, match="obs_dim=13"):
        pp.decode_observation(msg, 13)
    bad = pp.encode_observation(1, np.full(OBS_DIM, np.nan))
    with pytest.raises(pp.ProtocolError, match="non-finite"):
        pp.decode_observation(bad, OBS_DIM)
    with pytest.raises(pp.ProtocolError, match="labelled"):
        pp.decode_observation(pp.encode_action(1, np.zeros(47)), OBS_DIM)


def test_action_validation():
    a = np.linspace(-1, 1, 47, dtype=np.float32)
    np.testing.assert_array_equal(pp.decode_action(pp.encode_action(3, a)), a)
    for bad, match in [
        (np.zeros(46), r"shape \(47,\)"),
        (np.zeros((47, 1)), r"shape \(47,\)"),
        (np.r_[np.zeros(46), np.nan], "non-finite values \\(first at index 46\\)"),
        (np.r_[np.zeros(46), 1e6], "magnitude"),
        (["a"] * 47, "not numeric"),
    ]:
        with pytest.raises(pp.BadActionError, match=match):
            pp.validate_action(bad)
    with pytest.raises(pp.BadActionError, match="policy server error: boom"):
        pp.decode_action(pp.encode_error(3, "boom"))


def test_policy_info_round_trip():
    info = pp.PolicyInfo("/x/policy.pt", 979, 47, {"song": "stan"}, "policy_server")
    assert pp.PolicyInfo.from_msg(info.to_msg()) == info
    with pytest.raises(pp.ProtocolError):
        pp.PolicyInfo.from_msg(String(data="not json"))


# ---------------------------------------------------------------- loading and serving (no ROS)
def test_load_policy_reads_metadata_and_matches_module(tmp_path):
    path = write_policy(tmp_path / "p.pt", OBS_DIM, config={"lr": 3e-4})
    assert extra_file_names(path) == ["metadata.json"]
    pol = load_policy(path)
    assert pol.obs_dim == OBS_DIM and pol.metadata["method"] == "linear"
    obs = np.random.default_rng(0).normal(size=OBS_DIM).astype(np.float32)
    want = LinearPolicy(OBS_DIM)(torch.as_tensor(obs)).detach().numpy()
    # tol[same-machine]: rtol 1e-6 (~8 ulp), atol 0, on float32 outputs: both sides must round alike
    np.testing.assert_allclose(pol.act(obs), want, rtol=1e-6)
    assert load_policy(path, obs_dim=99).obs_dim == 99  # explicit override wins


def test_load_policy_errors(tmp_path):
    with pytest.raises(PolicyLoadError, match="does not exist"):
        load_policy(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a zip")
    with pytest.raises(PolicyLoadError, match="not a TorchScript archive"):
        load_policy(tmp_path / "junk.pt")
    torch.save(LinearPolicy(OBS_DIM).state_dict(), tmp_path / "sd.pt")
    with pytest.raises(PolicyLoadError, match="not a state_dict"):
        load_policy(tmp_path / "sd.pt")


@pytest.mark.parametrize("kind,match", [("nan", "non-finite"), ("short", r"shape \(47,\)")])
def test_serve_request_turns_bad_outputs_into_error_replies(tmp_path, kind, match):
    pol = load_policy(write_policy(tmp_path / f"{kind}.pt", OBS_DIM, kind))
    reply, error = serve_request(pol, pp.encode_observation(7, np.zeros(OBS_DIM)))
    assert error is not None and pp.message_seq(reply) == 7
    with pytest.raises(pp.BadActionError, match=match):
        pp.decode_action(reply)


# ---------------------------------------------------------------- the node, in its own process
@pytest.fixture
def ros_client():
    client = RosClient("policy_test_client")
    yield client.node, client.executor
    client.close()


def test_server_process_answers_and_survives_bad_requests(tmp_path, spawn, ros_client):
    node, ex = ros_client
    path = write_policy(tmp_path / "p.pt", OBS_DIM)
    server = spawn([sys.executable, "-m", "apr_sim.serve.policy_server", "--checkpoint", str(path)])
    replies: dict[int, Float32MultiArray] = {}
    infos: list[String] = []
    pub = node.create_publisher(Float32MultiArray, pp.OBSERVATION_TOPIC, REQUEST_QOS)
    node.create_subscription(
        Float32MultiArray, pp.ACTION_TOPIC, lambda m: replies.update({m.layout.data_offset: m}), REQUEST_QOS
    )
    node.create_subscription(String, pp.INFO_TOPIC, infos.append, LATCHED_QOS)
    spin = lambda: ex.spin_once(timeout_sec=0.05)  # noqa: E731
    assert wait_for(lambda: bool(infos) and pub.get_subscription_count() > 0, 30, spin), (
        "server never came up"
    )
    info = pp.PolicyInfo.from_msg(infos[0])
    assert info.obs_dim == OBS_DIM and info.action_dim == 47 and info.checkpoint == str(path)

    rng = np.random.default_rng(1)
    good = rng.normal(size=OBS_DIM).astype(np.float32)
    pub.publish(pp.encode_observation(1, good))
    pub.publish(pp.encode_observation(2, np.zeros(OBS_DIM + 3)))  # wrong size
    pub.publish(pp.encode_observation(3, np.full(OBS_DIM, np.inf)))  # non-finite
    pub.publish(Float32MultiArray(data=[1.0, 2.0]))  # no layout at all
    pub.publish(pp.encode_observation(5, good * 2))
    assert wait_for(lambda: {1, 2, 3, 5} <= replies.keys() and 0 in replies, 10, spin), replies.keys()
    want = LinearPolicy(OBS_DIM)
    # tol[same-machine] (block): rtol only (atol 0) on float32 outputs that may be near 0: same kernels
    np.testing.assert_allclose(
        pp.decode_action(replies[1]), want(torch.as_tensor(good)).detach().numpy(), rtol=1e-5
    )
    np.testing.assert_allclose(
        pp.decode_action(replies[5]), want(torch.as_tensor(good * 2)).detach().numpy(), rtol=1e-5
    )
    for seq, match in [(2, "obs_dim=12"), (3, "non-finite"), (0, "labelled")]:
        with pytest.raises(pp.BadActionError, match=match):
            pp.decode_action(replies[seq])
    assert server.poll() is None, "server died on a bad request"
    server.send_signal(signal.SIGINT)
    out, _ = server.communicate(timeout=10)
    assert server.returncode == 0, out
    assert "shutting down after 2 actions, 3 rejected requests" in out


def test_server_exits_with_clear_error_on_bad_checkpoint(tmp_path, spawn):
    cmd = [sys.executable, "-m", "apr_sim.serve.policy_server", "--checkpoint", str(tmp_path / "nope.pt")]
    proc = spawn(cmd)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 2 and "does not exist" in out


def test_loads_the_trainers_export(tmp_path):
    """apr_learning.rl.export's policy.pt loads here and serves deterministic residuals."""
    from apr_learning.rl import export
    from apr_learning.rl.config import TrainConfig
    from apr_learning.rl.policy import ActorCritic

    cfg = TrainConfig()
    agent = ActorCritic(
        OBS_DIM, 47, cfg.policy.hidden_sizes, cfg.policy.init_log_std, cfg.policy.normalize_obs
    )
    path = export.export_policy(agent, cfg, tmp_path / "policy.pt")
    pol = load_policy(path)
    assert pol.obs_dim == OBS_DIM and pol.metadata["song"] == cfg.song
    obs = np.random.default_rng(2).normal(size=OBS_DIM).astype(np.float32)
    module, _meta = export.load_exported(path)
    want = module(torch.as_tensor(obs)).detach().numpy()
    np.testing.assert_array_equal(pol.act(obs), want)
    reply, error = serve_request(pol, pp.encode_observation(9, obs))
    assert error is None
    np.testing.assert_array_equal(pp.decode_action(reply), want)
