"""torch.export (.pt2) beside TorchScript: same normalisation inside, policy_server loads either, and
both give the training policy's actions (on a real run's checkpoint and env observations)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from apr_learning.rl.checkpoint import load_checkpoint
from apr_learning.rl.config import make_config
from apr_learning.rl.export import agent_from_checkpoint, export_policy, load_exported, program_path
from apr_learning.rl.policy import ActorCritic
from apr_sim.env.piano_env import PianoEnv
from apr_sim.serve.policy_protocol import decode_action, encode_observation
from apr_sim.serve.policy_server import PolicyLoadError, load_policy, serve_request


def _agent(obs_dim: int = 30) -> ActorCritic:
    torch.manual_seed(0)
    agent = ActorCritic(obs_dim, 47, (64, 64), -0.5, normalize_obs=True)
    agent.obs_norm.update(torch.randn(500, obs_dim) * 3.0 + 1.0)
    with torch.no_grad():
        agent.actor[-1].weight.normal_(0.0, 0.5)  # a non-trivial policy, some actions clipped
    return agent


def _expected(agent: ActorCritic, obs: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return agent.mean_action(torch.as_tensor(obs)).clamp(-1, 1).numpy()


def test_both_exports_give_the_policy_actions_and_carry_metadata(tmp_path):
    agent = _agent()
    cfg = make_config("smoke", method="task", song="twinkle")
    pt = export_policy(agent, cfg, tmp_path / "policy.pt", {"env_config": {"lookahead": 10}})
    pt2 = program_path(pt)
    assert pt2 == tmp_path / "policy.pt2" and pt2.is_file()
    obs = (np.random.default_rng(0).normal(size=(8, 30)) * 3 + 1).astype(np.float32)
    want = _expected(agent, obs)
    assert np.abs(want).max() == 1.0  # the clip is exercised
    acts = {}
    for path in (pt, pt2):
        pol = load_policy(path)
        assert pol.obs_dim == 30 and pol.metadata["method"] == "task"
        assert pol.metadata["env_config"] == {"lookahead": 10}
        acts[path.suffix] = np.stack([pol.act(o) for o in obs])
        # float32: one observation at a time vs the batch of 8 rounds differently (~1e-6)
        # tol[any-x86]: float32, single vs batch rounding ~1e-6 ≪ 1e-5
        np.testing.assert_allclose(acts[path.suffix], want, atol=1e-5)
        reply, error = serve_request(pol, encode_observation(3, obs[0]))
        assert error is None
        np.testing.assert_array_equal(decode_action(reply), acts[path.suffix][0])
    # tol[same-machine]: two float32 runtimes; 1e-6 is about the rounding spread another CPU's kernels give
    np.testing.assert_allclose(acts[".pt2"], acts[".pt"], atol=1e-6)
    module, meta = load_exported(pt2)  # batches of any size
    assert meta["obs_dim"] == 30
    # tol[any-x86]: float32, batch-shape rounding ~1e-6 ≪ 1e-5
    np.testing.assert_allclose(module(torch.as_tensor(obs[:5])).detach().numpy(), want[:5], atol=1e-5)
    agent.obs_norm.update(torch.randn(100, 30) * 10)  # the live normaliser moves on; the file does not
    np.testing.assert_array_equal(load_policy(pt2).act(obs[0]), acts[".pt2"][0])


def test_bad_program_file_is_named(tmp_path):
    bad = tmp_path / "junk.pt2"
    bad.write_bytes(b"not a zip")
    with pytest.raises(PolicyLoadError, match=r"torch.export.load.*policy.pt2"):
        load_policy(bad)


def test_trained_run_exports_match_its_checkpoint_on_env_observations(tmp_path):
    run = tmp_path / "run"
    res = subprocess.run(
        [sys.executable, "-m", "apr_learning.train", "--song", "c_major_scale", "--method", "task",
         "--preset", "smoke", "--set", "num_iterations=2", "--set", "eval_every=2", "--out", str(run),
         "--no-progress", "--num-workers", "1"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    agent, cfg = agent_from_checkpoint(load_checkpoint(run / "checkpoints" / "latest.pt"))
    agent.eval()
    assert float(agent.obs_norm.count) > 1  # trained statistics, not the identity
    env = PianoEnv(cfg.song)
    obs, _ = env.reset(seed=0)
    seen = [obs]
    for _ in range(5):
        obs = env.step(env.prior_residual())[0]
        seen.append(obs)
    seen = np.asarray(seen, dtype=np.float32)
    want = _expected(agent, seen)
    for name in ("policy.pt", "policy.pt2"):
        pol = load_policy(run / name)
        assert pol.obs_dim == env.observation_dim
        # tol[any-x86]: float32, single vs batch rounding ~1e-6 ≪ 1e-5
        np.testing.assert_allclose(np.stack([pol.act(o) for o in seen]), want, atol=1e-5)
