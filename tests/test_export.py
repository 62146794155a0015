"""Policy export: TorchScript file with normalisation inside and JSON metadata; CLI from a run folder."""

import json
import subprocess
import sys

import pytest
import torch
from apr_learning.rl.checkpoint import CheckpointError, save_checkpoint
from apr_learning.rl.config import make_config
from apr_learning.rl.export import export_policy, export_run, load_exported
from apr_learning.rl.policy import ActorCritic


def trained_like_agent(obs_dim=30, hidden=(64, 64)):
    torch.manual_seed(0)
    agent = ActorCritic(obs_dim, 47, hidden, -0.5, normalize_obs=True)
    agent.obs_norm.update(torch.randn(500, obs_dim) * 3.0 + 1.0)
    with torch.no_grad():
        agent.actor[-1].weight.normal_(0.0, 0.5)  # a non-trivial policy
    return agent


def test_exported_module_matches_agent_mean_action(tmp_path):
    agent = trained_like_agent()
    cfg = make_config("smoke", method="task", song="twinkle")
    path = export_policy(agent, cfg, tmp_path / "policy.pt", {"env_config": {"lookahead": 10}})
    module = torch.jit.load(str(path))
    obs = torch.randn(30) * 3 + 1
    out = module(obs)
    assert out.shape == (47,) and out.dtype == torch.float32
    expected = agent.mean_action(obs[None])[0].clamp(-1, 1)
    # tol[any-x86]: float32 MLP, TorchScript vs eager kernels: ~1e-7 on actions in [-1, 1] ≪ 1e-5
    assert torch.allclose(out, expected, atol=1e-5)
    # batched and float64 input work too; deterministic
    assert module(obs.double()[None].repeat(3, 1)).shape == (3, 47)
    assert torch.equal(module(obs), module(obs))
    _, meta = load_exported(path)
    assert meta["obs_dim"] == 30 and meta["act_dim"] == 47 and meta["method"] == "task"
    assert meta["song"] == "twinkle" and meta["config"]["env"]["residual_scale"] == 0.03
    assert meta["env_config"] == {"lookahead": 10}
    json.dumps(meta)
    with pytest.raises(torch.jit.Error, match="wrong length"):
        module(torch.zeros(29))


def test_normalisation_is_inside_the_file(tmp_path):
    agent = trained_like_agent()
    path = export_policy(agent, make_config("smoke", method="task"), tmp_path / "p.pt")
    module = torch.jit.load(str(path))
    # tol[any-x86]: the same float32 cast on both sides: exact
    assert torch.allclose(module.obs_mean, agent.obs_norm.mean.float())
    # changing the live normaliser afterwards does not change the export
    obs = torch.randn(30)
    before = module(obs)
    agent.obs_norm.update(torch.randn(100, 30) * 10)
    assert torch.equal(torch.jit.load(str(path))(obs), before)


def test_export_cli_from_run_folder(tmp_path):
    agent = trained_like_agent()
    cfg = make_config("smoke", method="task")
    state = {"iteration": 7, "best_f1": 0.4, "config": cfg.to_dict(), "obs_dim": 30, "act_dim": 47,
             "agent": agent.state_dict(), "env_config": {"lookahead": 10}}  # fmt: skip
    save_checkpoint(tmp_path, state, best=True)
    out = subprocess.run(
        [sys.executable, "-m", "apr_learning.rl.export", str(tmp_path)], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    module, meta = load_exported(tmp_path / "policy.pt")
    assert meta["iteration"] == 7 and meta["best_f1"] == 0.4
    obs = torch.randn(30)
    # tol[any-x86]: float32 MLP, TorchScript vs eager kernels: ~1e-7 on actions in [-1, 1] ≪ 1e-5
    assert torch.allclose(module(obs), agent.mean_action(obs[None])[0].clamp(-1, 1), atol=1e-5)
    with pytest.raises(CheckpointError, match="train first"):
        export_run(tmp_path / "empty")
