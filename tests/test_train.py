"""Trainer: config (presets, YAML round trip, validation), baseline reward, and real training runs."""

import dataclasses
import math

import numpy as np
import pytest
import torch
from apr_learning.rl.baselines import fingertip_tracking_reward
from apr_learning.rl.config import ConfigError, TrainConfig, load_config, make_config, save_config
from apr_sim.env.config import EnvConfig

# ---- config ------------------------------------------------------------------------------------------


def test_paper_defaults():
    c = TrainConfig()
    assert c.policy.hidden_sizes == (1024, 256) and c.method_settings.disc_hidden_sizes == (1024, 256)
    assert (c.ppo.num_envs, c.ppo.num_steps, c.ppo.num_iterations) == (24, 512, 2000)
    assert (c.ppo.learning_rate, c.ppo.lr_decay, c.ppo.clip_coef, c.env.residual_scale) == (
        3e-4,
        0.999,
        0.2,
        0.03,
    )
    assert c.env == EnvConfig()  # the env's own defaults, not a copy
    for path, leaf in c.leaves().items():  # every key is documented (attribute docstrings)
        assert leaf.doc, f"{path} has no docstring"


def test_yaml_round_trip(tmp_path):
    for method in ("task", "pianomime", "apr"):
        c = make_config("smoke", song="twinkle", method=method, seed=7, reference="r.npz",
                        **{"env.physics.distal_coupling": True, "policy.hidden_sizes": (8, 4)})  # fmt: skip
        save_config(c, tmp_path)
        back = load_config(tmp_path)
        assert back == c and back.policy.hidden_sizes == (8, 4) and back.preset == "smoke"
        assert TrainConfig.from_dict(c.to_dict()) == c


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"method": "dagger"}, "method 'dagger' unknown"),
        ({"method": "apr"}, "needs a reference"),
        ({"method": "task", "num_minibatches": 3}, "divisible"),
        ({"method": "task", "gamma": 1.5}, "gamma"),
        ({"method": "task", "nonsense": 1}, "unknown config key 'nonsense'"),
        ({"method": "task", "iterations": 1}, "unknown config key 'iterations'.*env.ik.iterations"),
    ],
)
def test_bad_config_values_are_named(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        make_config("smoke", **kwargs)


def test_unknown_yaml_key_and_missing_run(tmp_path):
    (tmp_path / "config.yaml").write_text("song: x\nmethod: task\nlernin_rate: 1\n")
    with pytest.raises(ConfigError, match="lernin_rate"):
        load_config(tmp_path)
    with pytest.raises(ConfigError, match="no config.yaml"):
        load_config(tmp_path / "nope")


def test_workers_default_to_all_cores_capped_by_envs():
    import os

    assert make_config("paper", method="task").workers == min(os.cpu_count() or 1, 24)
    assert make_config("smoke", method="task", num_workers=8).workers == 2


# ---- PianoMime tracking reward ------------------------------------------------------------------------


def test_tracking_reward_xy_only_and_nan_targets():
    demo = np.zeros((3, 2, 5, 3))
    tips = np.zeros((3, 2, 5, 3))
    tips[1, ..., 2] = 0.5  # z offset only: ignored without use_z
    tips[2, 0, 0, 0] = 0.06  # one finger one margin past the bound in x
    r = fingertip_tracking_reward(tips, demo, bound=0.0, margin=0.06).tolist()  # arrays are read as float64
    # tol[any-x86] (block): float64 exp of constants (≤ 4 ulp), then float32; rel 1e-6 ≫ that
    assert r[0] == pytest.approx(1.0) and r[1] == pytest.approx(1.0)
    assert r[2] == pytest.approx((9 + 0.1) / 10)
    assert float(fingertip_tracking_reward(tips, demo, 0.0, 0.06, use_z=True)[1]) < 0.01
    demo[0, 1] = math.nan  # right hand has no target: averaged over the left only
    # tol[any-x86]: exact (zero distance)
    assert float(fingertip_tracking_reward(tips, demo, 0.0, 0.06)[0]) == pytest.approx(1.0)
    with pytest.raises(ValueError, match=r"\(\.\.\., 2, 5, 3\)"):
        fingertip_tracking_reward(np.zeros((2, 5, 2)), np.zeros((2, 5, 2)), 0.0, 0.1)


# ---- real training runs (MuJoCo env, real PPO/APR steps) ----------------------------------------------

SONG = "c_major_scale"  # built-in, 232 control steps


@pytest.fixture(scope="module")
def reference_npz(tmp_path_factory):
    """An APR reference set built from real env features (a perturbed IK-prior episode)."""
    from apr_hand.features import FEATURE_VERSION, transitions
    from apr_learning.dataset.build import Dataset, save_dataset
    from apr_sim.env.piano_env import PianoEnv

    env = PianoEnv(SONG)
    _, info = env.reset(seed=0)
    phis = [info["apr_features"]]
    rng = np.random.default_rng(0)
    for _ in range(80):
        _, _, _, _, info = env.step(rng.normal(0.0, 1.0, 47).astype(np.float32))
        phis.append(info["apr_features"])
    phi = np.asarray(phis)  # (T, 2, 41)
    tr = np.concatenate([transitions(phi[:, h]) for h in range(2)]).astype(np.float32)
    hand = np.repeat([0, 1], len(phi) - 1)
    meta = {"feature_version": FEATURE_VERSION, "source": "test: perturbed IK-prior episode"}
    path = tmp_path_factory.mktemp("ref") / "ref.npz"
    save_dataset(Dataset(tr, hand, hand.copy(), meta), path)
    return path


@pytest.fixture(scope="module")
def shared_envs():
    """One VecPianoEnv (2 envs, 1 worker) + eval env reused by the in-process runs (train resets them)."""
    from apr_learning.rl.train import make_envs

    envs, eval_env = make_envs(smoke_cfg("task", num_workers=1))
    yield {"envs": envs, "eval_env": eval_env}
    envs.close()


def smoke_cfg(method, reference=None, **kw):
    kw.setdefault("eval_every", 100)  # evaluate at the end only (keeps the test short)
    return make_config(
        "smoke", song=SONG, method=method, reference=str(reference) if reference else None, **kw
    )


def tb_scalars(run_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(run_dir / "tb"))
    ea.Reload()
    return {tag: [(e.step, e.value) for e in ea.Scalars(tag)] for tag in ea.Tags()["scalars"]}


@pytest.mark.parametrize("method", ["apr", "pianomime", "task"])
def test_smoke_run_checkpoint_resume_export(method, reference_npz, shared_envs, tmp_path):
    from apr_learning.rl.checkpoint import load_checkpoint
    from apr_learning.rl.train import train

    run = tmp_path / method
    cfg = smoke_cfg(method, reference_npz if method == "apr" else None)
    last = train(cfg, run, progress=False, **shared_envs)
    state = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert state["iteration"] == 3 and (run / "checkpoints" / "best.pt").is_file()
    assert load_config(run) == cfg
    tags = tb_scalars(run)
    expected = ["charts/f1_train", "charts/f1_eval", "charts/reward_task", "charts/reward_key",
                "charts/env_fps", "charts/learning_rate", "losses/policy_loss", "losses/value_loss",
                "losses/entropy", "losses/approx_kl",
                "charts/cpsi_eval", "charts/bse_eval", "charts/fac_eval"]  # fmt: skip
    for tag in expected:
        assert tag in tags, tag
    assert [s for s, _ in tags["charts/reward_task"]] == [64, 128, 192]  # env steps
    lrs = [v for _, v in tags["charts/learning_rate"]]
    # tol[any-x86]: float32 TensorBoard storage of the schedule: ≤ 6e-8 relative ≪ 1e-6
    assert lrs == pytest.approx([cfg.ppo.learning_rate * cfg.ppo.lr_decay**k for k in range(3)])
    if method == "apr":
        for tag in (
            "charts/reward_style",
            "charts/d_expert",
            "charts/d_policy",
            "losses/grad_penalty",
            "losses/disc_loss",
            "apr_diag/accuracy",
            "apr_diag/d_holdout_expert",
            "apr_diag/d_holdout_policy",
            "apr_diag/separation_top1",
        ):
            assert tag in tags, tag
        assert 0.0 <= last["apr_diag/accuracy"] <= 1.0
        assert 0.0 <= last["charts/reward_style"] <= 1.0
        assert len(state["method"]["replay"]["rows"]) == 3 * 64 * 2  # both hands of every transition
    if method == "pianomime":
        assert 0.0 < last["charts/reward_tracking"] <= 1.0
    else:
        assert "apr_diag/accuracy" not in tags or method == "apr"
    assert all(0.0 <= last[f"charts/{m}_eval"] < 5.0 for m in ("cpsi", "bse", "fac"))
    assert all(np.isfinite(v) for v in last.values())
    if method != "apr":
        check_exported_policy(run, method, 3, shared_envs["eval_env"])

    # resume continues the same run: iteration count, schedule, optimizer state (the CLI path of
    # resume is covered by test_kill_9_then_resume; in-process here for the method with most state)
    if method != "apr":
        return
    cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, num_iterations=5))
    train(cfg, run, resume=True, progress=False, **shared_envs)
    state2 = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert state2["iteration"] == 5
    assert state2["optimizer"]["state"][0]["step"] > state["optimizer"]["state"][0]["step"]
    steps = [s for s, _ in tb_scalars(run)["charts/learning_rate"]]
    assert steps == [64, 128, 192, 256, 320]
    # tol[any-x86]: float32 TensorBoard storage of the schedule: ≤ 6e-8 relative ≪ 1e-6
    assert tb_scalars(run)["charts/learning_rate"][-1][1] == pytest.approx(
        cfg.ppo.learning_rate * cfg.ppo.lr_decay**4
    )

    check_exported_policy(run, method, 5, shared_envs["eval_env"])


def check_exported_policy(run, method, iteration, env):
    """The exported policy loads with torch.jit.load alone and maps an env observation to 47-d."""
    from apr_learning.rl.export import load_exported

    module, meta = load_exported(run / "policy.pt")
    assert isinstance(torch.jit.load(str(run / "policy.pt")), torch.jit.ScriptModule)
    obs, _ = env.reset(seed=0)
    with torch.no_grad():
        action = module(torch.from_numpy(obs))
    assert action.shape == (47,) and torch.isfinite(action).all()
    assert meta["obs_dim"] == env.observation_dim and meta["method"] == method
    assert meta["iteration"] == iteration
    env.step(action.numpy())  # the env accepts it
    # and apr_sim's policy_server loads it and answers a protocol request with the same action
    from apr_sim.serve.policy_protocol import decode_action, encode_observation
    from apr_sim.serve.policy_server import load_policy, serve_request

    served = load_policy(run / "policy.pt")
    assert served.obs_dim == env.observation_dim
    reply, error = serve_request(served, encode_observation(7, obs))
    assert error is None
    # tol[same-machine]: float32 MLP twice; 1e-6 near 0 ≈ the rounding spread of another CPU's kernels
    assert np.allclose(decode_action(reply), action.numpy(), atol=1e-6)


def test_reproducible_for_a_seed(shared_envs, tmp_path):
    from apr_learning.rl.checkpoint import load_checkpoint
    from apr_learning.rl.train import train

    states = []
    for name in ("a", "b"):
        cfg = smoke_cfg("task", num_iterations=1, seed=5)
        train(cfg, tmp_path / name, progress=False, **shared_envs)
        states.append(load_checkpoint(tmp_path / name / "checkpoints" / "latest.pt")["agent"])
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])
    cfg = smoke_cfg("task", num_iterations=1, seed=6)
    train(cfg, tmp_path / "c", progress=False, **shared_envs)
    other = load_checkpoint(tmp_path / "c" / "checkpoints" / "latest.pt")["agent"]
    assert not torch.equal(other["actor.0.weight"], states[0]["actor.0.weight"])


def test_kill_9_then_resume(tmp_path):
    """SIGKILL a CLI training run mid-way; every checkpoint still loads and --resume continues."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from apr_learning.rl.checkpoint import CHECKPOINT_DIR, find_resume_checkpoint, load_checkpoint

    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "apr_learning.train", "--song", SONG, "--method", "task",
           "--preset", "smoke", "--iterations", "50", "--out", str(run), "--no-progress",
           "--num-workers", "1"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    latest = run / CHECKPOINT_DIR / "latest.pt"
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if latest.is_file() and len(list((run / CHECKPOINT_DIR).glob("iter_*.pt"))) >= 2:
                break
            time.sleep(0.05)  # polling a file, not waiting for a fixed time
        assert proc.poll() is None, proc.stderr.read()
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    for p in (run / CHECKPOINT_DIR).glob("*.pt"):
        load_checkpoint(p)  # none torn
    killed_at = max(load_checkpoint(p)["iteration"] for p in (run / CHECKPOINT_DIR).glob("*.pt"))
    assert 2 <= killed_at < 50
    # resume in its own session; Ctrl-C (SIGINT to the whole group, env workers included) once it
    # has checkpointed past the kill: a clean exit that keeps the iterations it completed
    resume = [sys.executable, "-m", "apr_learning.train", "--resume", str(run), "--iterations", "50",
              "--no-progress", "--num-workers", "1"]  # fmt: skip
    proc = subprocess.Popen(resume, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # fmt: skip
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            numbered = [int(p.stem.split("_")[1]) for p in (run / CHECKPOINT_DIR).glob("iter_*.pt")]
            if max(numbered, default=0) >= killed_at + 1:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read()
        os.killpg(proc.pid, signal.SIGINT)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert rc == 0, proc.stderr.read()[-2000:]
    reached = load_checkpoint(find_resume_checkpoint(run))["iteration"]
    assert reached >= killed_at + 1
    final = [*resume[:6], str(reached + 2), *resume[7:]]
    out = subprocess.run(final, capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr[-2000:]
    assert load_checkpoint(find_resume_checkpoint(run))["iteration"] == reached + 2
    assert (run / "policy.pt").is_file()
    # a fresh run into a folder that holds checkpoints is refused (no silent overwrite)
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert again.returncode != 0 and "--resume" in again.stderr


@pytest.mark.slow
@pytest.mark.parametrize("method", ["apr", "pianomime", "task"])
def test_logged_return_rises(method, reference_npz, tmp_path):
    """Real learning, not just running: with α = 0.3 and σ = 1 the initial exploration noise
    visibly hurts the IK prior, and PPO must learn to correct it. Each rollout is exactly one whole
    episode per env (num_steps = the song's 232 steps, envs start together), so the logged episodic
    task returns of successive iterations cover the same notes and are comparable. 2 envs x 12
    iterations: with 8, a seed's first-3 vs last-3 difference (noise ~6.5 at σ = 1) sometimes
    stayed under the bound while seeds 2 and 3 rose by 9-28 (measured)."""
    from apr_learning.rl.train import train

    cfg = smoke_cfg(
        method, reference_npz if method == "apr" else None, num_steps=232, num_iterations=12,
        learning_rate=3e-3, init_log_std=0.0, residual_scale=0.3, update_epochs=4, num_minibatches=4,
        eval_max_steps=1, checkpoint_every=100, num_workers=2,
    )  # fmt: skip
    train(cfg, tmp_path / method, progress=False)
    returns = [v for _, v in tb_scalars(tmp_path / method)["charts/episodic_return"]]
    assert len(returns) == 12
    first, last = np.mean(returns[:3]), np.mean(returns[-3:])
    assert last > first + 5.0, returns
