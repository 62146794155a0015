"""apr_sim.serve.policy_artifact: one reader for exported policies (.pt / .pt2), their metadata and the
EnvConfig they were trained with; piano_sim builds its env with that config and its seed."""

from __future__ import annotations

import dataclasses
import json
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from apr_sim.env.config import EnvConfig, env_config_to_dict
from apr_sim.serve.policy_artifact import (
    PROGRAM,
    TORCHSCRIPT,
    PolicyArtifactError,
    PolicyFileMissingError,
    env_config_from_metadata,
    extra_file_names,
    load,
    read_metadata,
    records_env_config,
)
from apr_sim.world.piano_geometry import midi_to_key
from apr_sim.world.songs import Note, Song

ALPHA = 0.1  # not EnvConfig's default α = 0.03
TRAINED_ENV = EnvConfig(residual_scale=ALPHA, init_qpos_noise=0.01)  # the noise makes the seed matter


def _short_song() -> Song:
    """0.6 s: an env that builds in a moment."""
    return Song(name="short", notes=[Note(midi_to_key(62), 0.1, 0.5, 80, "right")])


class _Log:
    """Stands in for an rclpy logger: keeps every message."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def info(self, msg: str) -> None:
        self.lines.append(f"info: {msg}")

    def warning(self, msg: str) -> None:
        self.lines.append(f"warning: {msg}")

    def error(self, msg: str) -> None:
        self.lines.append(f"error: {msg}")


class _Doubler(torch.nn.Module):
    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return obs * 2.0


@pytest.fixture(scope="module")
def obs_dim() -> int:
    from apr_sim.env.piano_env import PianoEnv

    assert TRAINED_ENV.residual_scale != EnvConfig().residual_scale
    return int(PianoEnv(_short_song(), config=TRAINED_ENV).observation_dim)


@pytest.fixture(scope="module")
def exported(tmp_path_factory, obs_dim):
    """(agent, policy.pt, policy.pt2) of a tiny actor exported as the trainer does (α = 0.1)."""
    from apr_learning.rl.config import make_config
    from apr_learning.rl.export import export_policy, program_path
    from apr_learning.rl.policy import ActorCritic

    torch.manual_seed(0)
    cfg = make_config("smoke", method="task", song="c_major_scale", **{"env.residual_scale": ALPHA})
    agent = ActorCritic(obs_dim, 47, (8,), cfg.policy.init_log_std, cfg.policy.normalize_obs)
    with torch.no_grad():
        agent.actor[-1].weight.normal_(0.0, 0.5)  # a non-trivial residual
    path = tmp_path_factory.mktemp("policy") / "policy.pt"
    export_policy(agent, cfg, path, {"env_config": env_config_to_dict(TRAINED_ENV)})
    assert program_path(path).is_file()
    return agent, path, program_path(path)


# ---------------------------------------------------------------- round trips
def test_load_round_trips_both_formats(exported, obs_dim):
    agent, pt, pt2 = exported
    obs = np.random.default_rng(0).normal(size=(3, obs_dim)).astype(np.float32)
    with torch.no_grad():
        want = agent.mean_action(torch.as_tensor(obs)).clamp(-1, 1).numpy()
    for path, kind in ((pt, TORCHSCRIPT), (pt2, PROGRAM)):
        art = load(path)
        assert art.path == path and art.kind == kind and art.obs_dim == obs_dim
        assert art.env_config == TRAINED_ENV  # the env config read back is the one written
        assert art.metadata["env_config"] == env_config_to_dict(TRAINED_ENV)
        assert art.metadata["residual_scale"] == ALPHA and art.metadata["method"] == "task"
        assert read_metadata(path) == art.metadata  # the cheap reader agrees
        assert extra_file_names(path) == ["metadata.json"]
        with torch.no_grad():
            # tol[any-x86]: float32 MLP, batch-shape rounding ~1e-6 ≪ 1e-5
            np.testing.assert_allclose(art.module(torch.as_tensor(obs)).numpy(), want, atol=1e-5)
            one = art.policy(torch.as_tensor(obs[0]))  # one observation, whichever the format
        assert one.shape == (47,)
        # tol[any-x86]: float32 MLP, one observation vs a batch: ~1e-6 ≪ 1e-5
        np.testing.assert_allclose(one.numpy(), want[0], atol=1e-5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        art.obs_dim = 1  # type: ignore[misc]


def test_old_artifacts_fall_back_to_the_training_config_then_the_defaults(tmp_path, exported):
    from apr_learning.rl.config import make_config
    from apr_learning.rl.export import export_policy, load_exported

    agent, _, _ = exported
    cfg = make_config("smoke", method="task", **{"env.residual_scale": ALPHA, "env.lookahead": 5})
    path = export_policy(agent, cfg, tmp_path / "no_env_config.pt")  # no env_config recorded
    art = load(path)
    assert art.env_config == EnvConfig(residual_scale=ALPHA, lookahead=5)  # what train builds
    module, meta = load_exported(path)  # apr_learning's shorthand reads the same file
    assert meta == art.metadata and meta["obs_dim"] == art.obs_dim and module is not None
    assert env_config_from_metadata({"obs_dim": 3}) == EnvConfig()
    assert not records_env_config({"obs_dim": 3}) and records_env_config(art.metadata)


# ---------------------------------------------------------------- errors
def _zip(path: Path, members: dict[str, str]) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        for name, text in members.items():
            zf.writestr(name, text)
    return path


def test_clear_errors(tmp_path):
    with pytest.raises(PolicyFileMissingError, match=r"missing\.pt does not exist.*apr_learning\.rl\.export"):
        load(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a zip")
    with pytest.raises(PolicyArtifactError, match=r"junk\.pt is not a TorchScript archive"):
        load(tmp_path / "junk.pt")
    with pytest.raises(PolicyArtifactError, match=r"junk\.pt is not a TorchScript archive"):
        read_metadata(tmp_path / "junk.pt")
    (tmp_path / "junk.pt2").write_bytes(b"not a zip")
    with pytest.raises(
        PolicyArtifactError, match=r"torch\.export\.load\(.*junk\.pt2\).*torch\.export program"
    ):
        load(tmp_path / "junk.pt2")
    # A TorchScript zip without metadata: the module alone loads only when asked for.
    bare = tmp_path / "bare.pt"
    torch.jit.save(torch.jit.script(_Doubler()), str(bare))
    with pytest.raises(
        PolicyArtifactError, match=r"bare\.pt has no metadata\.json.*apr_learning\.rl\.export"
    ):
        load(bare)
    assert read_metadata(bare, required=False) == {}
    art = load(bare, require_metadata=False)
    assert art.obs_dim is None and art.metadata == {} and art.env_config == EnvConfig()
    # Zips that are not policies, or whose metadata is malformed.
    sd = tmp_path / "sd.pt"
    torch.save({"w": torch.zeros(2)}, sd)
    with pytest.raises(PolicyArtifactError, match=r"torch\.jit\.load\(.*sd\.pt\).*not a state_dict"):
        load(sd)
    for name, text, match in [
        ("list.pt", "[1, 2]", "holds a list, not a JSON object"),
        ("broken.pt", "{obs_dim", "is not valid JSON"),
    ]:
        path = _zip(tmp_path / name, {"archive/extra/metadata.json": text})
        with pytest.raises(PolicyArtifactError, match=rf"{name}: metadata\.json {match}"):
            read_metadata(path)
    meta = {"obs_dim": 4, "env_config": {"no_such_setting": 1}}
    torch.jit.save(
        torch.jit.script(_Doubler()),
        str(tmp_path / "bad_env.pt"),
        _extra_files={"metadata.json": json.dumps(meta)},
    )
    with pytest.raises(PolicyArtifactError, match=r"bad_env\.pt: .*not a valid EnvConfig.*no_such_setting"):
        load(tmp_path / "bad_env.pt")
    no_dim = tmp_path / "no_dim.pt"
    torch.jit.save(torch.jit.script(_Doubler()), str(no_dim), _extra_files={"metadata.json": '{"song": "x"}'})
    with pytest.raises(
        PolicyArtifactError, match=r"no_dim\.pt: metadata\.json has no positive integer obs_dim"
    ):
        load(no_dim)


def test_policy_server_and_evaluate_keep_their_error_types(tmp_path, exported):
    from apr_learning.eval.evaluate import EvaluationError, load_method, policy_metadata
    from apr_sim.serve.policy_server import PolicyLoadError, load_policy

    _, pt, pt2 = exported
    with pytest.raises(PolicyLoadError, match="does not exist") as info:
        load_policy(tmp_path / "missing.pt")
    assert isinstance(info.value, PolicyArtifactError)
    assert load_policy(pt2).obs_dim == load(pt).obs_dim
    assert load_method(pt2).metadata == policy_metadata(pt)
    with pytest.raises(EvaluationError, match="checkpoint not found"):
        load_method(tmp_path / "missing.pt")


# ---------------------------------------------------------------- piano_sim
def test_piano_sim_env_has_the_policys_config_and_uses_the_seed(exported, obs_dim):
    from apr_sim.serve.piano_sim import make_env
    from apr_sim.serve.policy_client import policy_env_config
    from apr_sim.serve.policy_protocol import PolicyInfo

    _, pt, pt2 = exported
    log = _Log()
    config = policy_env_config(str(pt), None, log)
    assert config == TRAINED_ENV and any(f"residual_scale={ALPHA}" in line for line in log.lines), log.lines
    assert policy_env_config(str(pt2), None, log) == TRAINED_ENV
    env = make_env(_short_song(), None, config)
    assert env.config.residual_scale == ALPHA and env.config == TRAINED_ENV
    assert env.observation_dim == obs_dim
    assert make_env(_short_song(), None).config == EnvConfig()

    # A running server: the metadata it announces says the same; without any, the default, logged.
    served = PolicyInfo(str(pt), obs_dim, 47, load(pt).metadata, "policy_server")
    assert policy_env_config(None, served, log) == TRAINED_ENV
    log.lines.clear()
    assert policy_env_config(None, PolicyInfo("elsewhere.pt", obs_dim, 47, {}, "x"), log) == EnvConfig()
    assert log.lines and "default EnvConfig" in log.lines[-1] and log.lines[-1].startswith("warning")
    assert policy_env_config(None, None, log) == EnvConfig() and "default EnvConfig" in log.lines[-1]
    assert policy_env_config(str(pt.parent / "missing.pt"), None, log) == EnvConfig()
    assert log.lines[-1].startswith("error") and "does not exist" in log.lines[-1]


def test_piano_sim_node_plays_the_policy_under_its_env_config(exported, spawn):
    """End to end: ``piano_sim --policy`` logs the policy's α and every step uses the policy."""
    _, pt, _ = exported
    cmd = [sys.executable, "-m", "apr_sim.serve.piano_sim", "--song", "c_major_scale", "--policy", str(pt)]
    proc = spawn([*cmd, "--max-steps", "3", "--seed", "2"])
    out, _ = proc.communicate(timeout=180)
    assert proc.returncode == 0, out
    assert f"env config of {pt}: residual_scale={ALPHA}, init_qpos_noise=0.01" in out, out
    assert "policy_steps=3 prior_steps=0" in out, out
