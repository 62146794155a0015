"""WarpPianoEnv (MuJoCo Warp, on Warp's CPU device) against PianoEnv, and the trainer on it.

Tolerances, and why: MuJoCo Warp integrates in float32 where C MuJoCo uses float64, and the prior's
QP has a nearly flat null space (docs/world.md), so the two envs' joint angles drift apart over an
episode (2e-3 rad after 5 steps, tenths of a radian after 20) while what they play stays the same:
over the whole of the built-in twinkle under the prior, 99.6 % of the (step, key) activations
agree, F1 0.731 vs 0.729 and the mean r^G 2.208 vs 2.217 (``bench/warp_parity.py``; Stan_1 and
rousseau_twinkle in docs/training.md). The tests hold the first steps tight (before the drift) and
check formulas on Warp's own state; whole-episode statistics are the bench's, not a test's (another
CPU's round-off diverges elsewhere in a chaotic episode). The first test of a fresh kernel cache compiles
MuJoCo Warp's kernels (minutes on a CPU); ``WARP_CACHE_PATH`` keeps them inside the CI run.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco_warp")

from apr_learning.methods import MethodContext, method_class  # noqa: E402
from apr_learning.rl.collect import EnvCursor, RolloutStorage, collect_rollout  # noqa: E402
from apr_learning.rl.config import make_config  # noqa: E402
from apr_learning.rl.policy import ActorCritic  # noqa: E402
from apr_sim.adapters.gym_env import PianoVectorEnv  # noqa: E402
from apr_sim.batched.warp_env import WarpPianoEnv  # noqa: E402
from apr_sim.env.piano_env import PianoEnv  # noqa: E402
from apr_sim.env.reward import key_press_reward, sustain_reward, task_reward  # noqa: E402
from apr_sim.world.songs import Note, Song  # noqa: E402

pytestmark = pytest.mark.timeout(1200)
DEVICE = os.environ.get("APR_WARP_TEST_DEVICE", "cpu")  # scripts/gpu_check.sh runs them on cuda

SHORT = Song(
    name="three_notes",
    notes=[
        Note(key=39, start=0.1, end=0.4),
        Note(key=43, start=0.45, end=0.7),
        Note(key=46, start=0.75, end=0.9),
    ],
    source="test",
)


@pytest.fixture(scope="module")
def twinkle_pair():
    return WarpPianoEnv("twinkle", 2, device=DEVICE), PianoEnv("twinkle")


def test_reset_and_first_steps_match_piano_env(twinkle_pair):
    warp, cpu = twinkle_pair
    obs_w, info_w = warp.reset(seed=0)
    obs_c, info_c = cpu.reset(seed=0)
    assert obs_w.shape == (2, cpu.observation_dim)
    # tol[any-x86] (block): float32 (Warp) vs float64 (C) of the same reset state: ~1e-7 ≪ 1e-5
    np.testing.assert_allclose(obs_w[0], obs_c, atol=1e-5)
    np.testing.assert_allclose(obs_w[1], obs_c, atol=1e-5)
    np.testing.assert_allclose(info_w["apr_features"][0], info_c["apr_features"], atol=1e-5)
    for _ in range(5):
        res = cpu.prior_residual().astype(np.float32)
        obs_w, r_w, term_w, _, iw = warp.step(np.stack([res, res]))
        obs_c, r_c, _, _, ic = cpu.step(res)
        # tol[any-x86] (block): 5 steps, before the QP null space drifts (2e-3 rad here; passes on
        # AMD EPYC too): float32 vs float64 physics, bounds 2.5x or more above the measured gap
        np.testing.assert_allclose(r_w, r_c, atol=1e-4)  # both worlds: same residuals, same world
        np.testing.assert_array_equal(iw["key_activation"][0], ic["key_activation"])
        np.testing.assert_allclose(iw["hand_joints"][0], ic["hand_joints"], atol=5e-3)
        np.testing.assert_allclose(iw["ik_action"][0], ic["ik_action"], atol=5e-3)
        np.testing.assert_allclose(iw["fingertips"][0], ic["fingertips"], atol=1e-3)
        np.testing.assert_allclose(iw["apr_features"][0], ic["apr_features"], atol=5e-2)
        assert set(iw["reward_terms"]) == set(ic["reward_terms"])
        assert not term_w.any()
    np.testing.assert_array_equal(iw["hand_joints"][0], iw["hand_joints"][1])  # worlds are independent copies


def test_task_reward_is_piano_envs_reward_of_warps_own_state(twinkle_pair):
    """Over 60 steps of the prior (world 0) and the prior plus a random residual (world 1), every
    step's r^G is PianoEnv's reward functions of the Warp world's own key state and goals: the
    formula, not the trajectory, so it holds on any CPU. How closely the two backends' whole
    episodes agree (key activations, F1, r^G over songs, against a perturbation yardstick) is
    ``bench/warp_parity.py``'s to measure: two long chaotic trajectories are no test."""
    warp, cpu = twinkle_pair
    warp.reset(seed=0), cpu.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(60):
        res = cpu.prior_residual().astype(np.float32)
        noisy = (res + rng.normal(0, 0.3, res.shape)).astype(np.float32)
        _, r_w, _, _, iw = warp.step(np.stack([res, noisy]))
        cpu.step(res)  # keeps the host env's prior in step with world 0
        for k in range(2):
            terms = {
                "key": key_press_reward(iw["goal_keys"][k], iw["key_state"][k], iw["key_activation"][k]),
                "sustain": sustain_reward(iw["goal_sustain"][k], float(iw["sustain_state"][k] >= 0.5)),
                "forearm": iw["reward_terms"]["forearm"][k],
            }
            # tol[any-x86]: the same float64 sum of three terms in another order; 1e-9 ≫ its round-off
            assert r_w[k] == pytest.approx(task_reward(terms), abs=1e-9)


def test_auto_reset_matches_vec_env_semantics():
    env = WarpPianoEnv(SHORT, 2, device=DEVICE)
    obs0, info0 = env.reset(seed=0)
    steps = env.num_steps
    assert steps < 25
    zero = np.zeros((2, env.action_dim), dtype=np.float32)
    for t in range(steps):
        obs, _, term, trunc, info = env.step(zero)
        assert not trunc.any()
        assert term.all() == (t == steps - 1)
    # The terminal step's info and observation are kept; the returned obs is the new episode's first.
    assert info["done"].all() and (info["t"] == steps - 1).all()
    # tol[any-x86] (block): the same reset state twice in float32: exact here, 1e-5 ≫ any reordering
    np.testing.assert_allclose(obs, obs0, atol=1e-5)
    assert not np.allclose(info["final_observation"], obs0)
    np.testing.assert_allclose(info["reset_apr_features"], info0["apr_features"], atol=1e-5)
    _, _, _, _, info = env.step(zero)
    assert (info["t"] == 0).all()


def test_gym_vector_env_runs_on_the_warp_backend():
    """gymnasium's VectorEnv over the warp backend: batched spaces, float32 observations, same-step
    auto-reset with the terminal observations in final_obs, masked by _final_obs."""
    vec = PianoVectorEnv(SHORT, 2, backend="warp", device=DEVICE)
    try:
        obs0, _ = vec.reset(seed=0)
        assert vec.observation_space.contains(obs0) and obs0.shape == (2, vec.vec.observation_dim)
        vec.action_space.seed(0)
        for t in range(vec.vec.num_steps):
            obs, reward, term, trunc, info = vec.step(vec.action_space.sample())
            assert reward.shape == (2,) and reward.dtype == np.float64 and np.isfinite(reward).all()
            assert not trunc.any() and info["_final_obs"].all() == term.all() == (t == vec.vec.num_steps - 1)
        for i in range(2):
            np.testing.assert_array_equal(info["final_obs"][i], info["final_observation"][i])
        # tol[any-x86]: the same reset state twice in float32: 1e-5 ≫ any reordering
        np.testing.assert_allclose(obs, obs0, atol=1e-5)  # auto-reset: the next episode's first obs
    finally:
        vec.close()


def test_bad_residuals_are_named():
    env = WarpPianoEnv(SHORT, 2, device=DEVICE)
    with pytest.raises(ValueError, match=r"residuals must be \(2, 47\)"):
        env.step(np.zeros((3, 47), dtype=np.float32))
    bad = np.zeros((2, 47), dtype=np.float32)
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        env.step(bad)


class HostView:
    """The same worlds seen through their numpy API only: the collector takes its host path."""

    supports_async, on_device = False, False

    def __init__(self, env):
        self.env, self.num_envs = env, env.num_envs
        self.observation_dim, self.action_dim = env.observation_dim, env.action_dim

    def reset(self, seed=None):
        return self.env.reset(seed)

    def step(self, residuals):
        return self.env.step(residuals)

    def close(self):
        self.env.close()


def test_device_rollout_equals_the_host_rollout():
    """The same worlds, policy and seed through collect_rollout's two inputs, the numpy arrays of a
    host env (host storage) and the tensors of a DeviceVecEnv (device storage): the same transitions."""
    cfg = make_config("smoke", method="pianomime", num_envs=2, num_steps=6, rollout_groups=1)
    env = WarpPianoEnv(SHORT, 2, device=DEVICE)
    agent = ActorCritic(
        env.observation_dim, env.action_dim, cfg.policy.hidden_sizes, cfg.policy.init_log_std, True
    )
    dev = torch.device(DEVICE)
    agent = agent.to(dev)
    method = method_class("pianomime")(cfg.method_settings, MethodContext(cfg, dev, torch.Generator()))
    out = []
    for envs in (HostView(env), env):
        torch.manual_seed(3)
        cursor = EnvCursor.reset(envs, 5, need_features=True)
        storage = RolloutStorage.zeros(cfg.ppo.num_steps, 2, env.observation_dim, env.action_dim)
        storage = storage.to(cursor.obs.device)
        assert storage.obs.device.type == ("cpu" if envs is not env else dev.type)
        stats = collect_rollout(envs, agent, storage, cursor, cfg, dev, method=method)
        out.append((storage, stats))
    (s_host, st_host), (s_dev, st_dev) = out
    for name in ("obs", "actions", "logp", "values", "r_task", "r_aux", "dones", "phi", "phi_next"):
        got, want = getattr(s_dev, name).cpu(), getattr(s_host, name)
        # tol[same-machine]: one env stepped by two loops; the policy's float32 ops in another order
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5, msg=name)
    # tol[same-machine] (block): statistics of those same transitions
    assert st_dev.f1 == pytest.approx(st_host.f1, abs=1e-6)
    for k, v in st_host.reward_terms.items():
        assert st_dev.reward_terms[k] == pytest.approx(v, abs=1e-6)


def test_train_runs_on_the_warp_backend(tmp_path):
    """Real training steps through train(): the device rollout, APR update and PPO, a checkpoint."""
    from apr_learning.dataset.build import build_dataset, save_dataset
    from apr_learning.rl.train import train

    reference = tmp_path / "ref.npz"
    save_dataset(
        build_dataset([Path(__file__).resolve().parents[1] / "bags" / "synthetic_reference"]), reference
    )
    cfg = make_config(
        "smoke", song="twinkle", method="apr", reference=str(reference), num_steps=8, num_iterations=2,
        env_backend="warp", device=DEVICE, eval_max_steps=16, eval_every=2,
    )  # fmt: skip
    env = WarpPianoEnv("twinkle", cfg.ppo.num_envs, config=cfg.env, device=DEVICE)
    scalars = train(
        cfg, tmp_path / "run", progress=False, envs=env, eval_env=PianoEnv("twinkle", config=cfg.env)
    )
    assert np.isfinite(scalars["charts/f1_eval"])
    assert any((tmp_path / "run" / "checkpoints").iterdir())
