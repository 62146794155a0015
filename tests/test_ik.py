"""IK prior: actuator mapping, target tracking (mm), and a pressed fingertip sounding its key only."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from apr_hand.spec import ACTION_DIM
from apr_sim.env.config import EnvConfig
from apr_sim.env.piano_env import PianoEnv
from apr_sim.world.forearm import ik_hands_model
from apr_sim.world.ik import (
    TARGET_SITES,
    IKConfig,
    IKPrior,
    IKTargetError,
    hand_qp_layouts,
    joint_to_actuator_matrix,
    rest_qpos,
)
from apr_sim.world.piano_geometry import NUM_KEYS, is_black, midi_to_key
from apr_sim.world.songs import Note, Song

TIPS = [i for i, s in enumerate(TARGET_SITES) if not s.endswith("wrist_site")]


def _random_q(model: mujoco.MjModel, rng: np.random.Generator, scale: float) -> np.ndarray:
    q = rest_qpos(model) + rng.normal(0.0, scale, model.nq)
    lo, hi = model.jnt_range.T
    q = np.clip(q, lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo))
    for side in ("lh_", "rh_"):
        for f in ("FF", "MF", "RF", "LF"):  # reachable = respects the J1 = J2 coupling
            q[model.joint(side + f + "J1").qposadr[0]] = q[model.joint(side + f + "J2").qposadr[0]]
    return q


def test_actuator_targets_match_mujoco_actuator_lengths():
    model = ik_hands_model()
    data = mujoco.MjData(model)
    mat = joint_to_actuator_matrix(model)
    rng = np.random.default_rng(0)
    for _ in range(3):
        data.qpos[:] = _random_q(model, rng, 0.3)
        mujoco.mj_forward(model, data)
        # tol[any-x86]: float64 sums of ≤ 2 joint angles: ≤ 1 ulp ≪ 1e-12
        np.testing.assert_allclose(mat @ data.qpos, data.actuator_length, atol=1e-12)
    # A tendon actuator's target is q_J1 + q_J2.
    a = model.actuator("rh_A_FFJ0").id
    assert mat[a, model.joint("rh_FFJ1").qposadr[0]] == 1.0
    assert mat[a, model.joint("rh_FFJ2").qposadr[0]] == 1.0
    assert mat[a].sum() == 2.0


def test_ik_reaches_reachable_targets_to_a_few_mm():
    model = ik_hands_model()
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    ik = IKPrior()
    for _ in range(3):
        data.qpos[:] = _random_q(model, rng, 0.15)
        data.qpos[[0, 1, 27, 28]] += rng.uniform(-0.05, 0.05, 4)  # move the forearms too
        mujoco.mj_kinematics(model, data)
        targets = data.site_xpos[[model.site(s).id for s in TARGET_SITES]].copy()
        ik.reset()
        for _ in range(40):
            action = ik.solve(targets)
        err = np.linalg.norm(ik.site_positions() - targets, axis=1)
        assert err[TIPS].mean() < 0.003 and err[TIPS].max() < 0.008, err * 1e3
        assert action.shape == (46,)
        lo, hi = model.actuator_ctrlrange.T
        assert np.all(action >= lo) and np.all(action <= hi)


def _stan_tracking_errors(pianomime_dir, ik_config: IKConfig) -> np.ndarray:
    """(T, 10) fingertip errors of the open-loop IK following Stan_1, one solve per control step."""
    env = PianoEnv("stan", songs_dir=pianomime_dir, config=EnvConfig(ik_loop="open", ik=ik_config))
    ik = env.ik
    ik.reset(env.start_pose())
    errs = []
    for t in range(env.num_steps):  # one solve per control step, as in the env
        ik.solve(env.targets[t])
        errs.append(np.linalg.norm(ik.site_positions() - env.targets[t], axis=1)[TIPS])
    return np.array(errs)


def test_relaxed_ik_tracks_stan_demonstration(pianomime_dir):
    """The relaxed ablation prior (posture + coupling tasks, 2 iterations): the earlier bound."""
    errs = _stan_tracking_errors(pianomime_dir, IKConfig.relaxed())
    print(f"Stan_1 relaxed IK fingertip error: mean {errs.mean() * 1e3:.2f} mm")
    assert errs.mean() < 0.008


def test_pianomime_ik_tracks_stan_right_hand_and_hits_left_limits(pianomime_dir):
    """PianoMime's QP (one undamped step, no posture task): the right hand tracks to a few mm; the
    left hand's wide Stan_1 spans drive its abduction joints onto their limits (no posture term pulls
    them back), so its thumb lags by centimetres. Measured: right 3.8 mm, left 13.4 mm mean (5.8 and
    18.8 mm under the earlier forearm slides)."""
    errs = _stan_tracking_errors(pianomime_dir, IKConfig())
    left, right = errs[:, :5], errs[:, 5:]
    print(f"Stan_1 PianoMime IK error: left {left.mean() * 1e3:.1f} mm, right {right.mean() * 1e3:.1f} mm")
    assert right.mean() < 0.008
    assert left.mean() < 0.025


def test_closed_loop_prior_follows_the_simulator_state(pianomime_dir):
    """a^IK solved from the live state: perturbing the sim's joints changes the next prior action
    (the open-loop and cached priors ignore it)."""
    actions = {}
    for loop in ("closed", "open", "cached"):
        env = PianoEnv("stan", songs_dir=pianomime_dir, config=EnvConfig(ik_loop=loop))
        env.reset(seed=0)
        env.step(env.prior_residual())
        ref = env.prior_action.copy()
        env.reset(seed=0)
        ffj3 = env.model.joint("rh_FFJ3").qposadr[0]
        env.data.qpos[ffj3] += 0.3  # bend the right index MCP by 0.3 rad
        mujoco.mj_forward(env.model, env.data)
        env.step(env.prior_residual())
        actions[loop] = np.abs(env.prior_action - ref).max()
    assert actions["closed"] > 0.05, actions
    # tol[same-machine]: two runs of the same solves: 0 here; cond~1e14 null space differs across CPUs
    assert actions["open"] < 1e-9 and actions["cached"] < 1e-9, actions


def test_bad_targets_raise():
    ik = IKPrior()
    with pytest.raises(IKTargetError, match=r"\(12, 3\)"):
        ik.solve(np.zeros((10, 3)))
    bad = ik.site_positions()
    bad[3, 1] = np.nan
    with pytest.raises(IKTargetError):
        ik.solve(bad)


@pytest.mark.parametrize("pitch", [64, 66])  # E4 (white) and F#4 (black)
def test_pressed_fingertip_activates_its_key_and_no_neighbour(pitch):
    key = midi_to_key(pitch)
    assert is_black(key) == (pitch == 66)
    song = Song(name=f"one_note_{pitch}", notes=[Note(key, 0.5, 1.25, 80, "right")])
    env = PianoEnv(song)
    env.reset(seed=0)
    active = np.zeros((env.num_steps, NUM_KEYS), dtype=bool)
    for t in range(env.num_steps):
        _, _, done, _, info = env.step(np.zeros(ACTION_DIM))
        active[t] = info["key_activation"]
    goal = env.goal[:, key] > 0.5
    assert active[goal, key].mean() >= 0.6  # sounds through most of the note
    others = np.delete(active, key, axis=1)
    assert not others.any(), f"other keys sounded: {np.unique(np.nonzero(active)[1])}"
    assert done


@pytest.mark.parametrize("name", ["pianomime_no_lm", "relaxed"])
def test_direct_qp_equals_mink(name):
    """The per-hand direct QP and mink's solve_ik give the same step (μ = 0 so the split is exact).

    PianoMime's weights (W = 1e4, damping 1e-6) make the QP's null space nearly flat (condition
    ~1e14): the null-space joints agree only to ~1e-3 rad between any two solvers, and through the
    nonlinear FK the sites to ~1e-6 m. The relaxed prior is well conditioned: 1e-7 everywhere."""
    base = IKConfig(lm_damping=0.0) if name == "pianomime_no_lm" else IKConfig.relaxed()
    model = ik_hands_model()
    data = mujoco.MjData(model)
    rng = np.random.default_rng(5)
    direct, ref = IKPrior(base), IKPrior(base.with_(backend="mink"))
    for _ in range(4):
        q = _random_q(model, rng, 0.2)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        targets = data.site_xpos[[model.site(s).id for s in TARGET_SITES]] + rng.normal(0, 0.01, (12, 3))
        start = _random_q(model, rng, 0.2)
        a, b = direct.solve(targets, start), ref.solve(targets, start)
        tol = 1e-7 if name == "relaxed" else 1e-3
        # tol[any-x86]: sites via the well-conditioned task space: ~1e-6 m (docstring) ≪ 1e-5
        np.testing.assert_allclose(direct.site_positions(), ref.site_positions(), atol=min(tol, 1e-5))
        # tol[same-machine]: pianomime_no_lm: null space of a cond~1e14 QP is set by round-off (docstring)
        np.testing.assert_allclose(direct.q, ref.q, atol=tol)
        # tol[same-machine]: pianomime_no_lm: null space of a cond~1e14 QP is set by round-off (docstring)
        np.testing.assert_allclose(a, b, atol=2 * tol)


def test_direct_qp_levenberg_marquardt_term_is_per_hand_and_limits_hold():
    """With the left hand's targets already met, mink's μ (summed over both hands) equals the right
    hand's own μ, so the two backends must agree; far right targets make μ and the limits matter."""
    model = ik_hands_model()
    rng = np.random.default_rng(6)
    lo, hi = model.jnt_range.T
    for _ in range(4):
        start = _random_q(model, rng, 0.3)
        direct, ref = IKPrior(), IKPrior(IKConfig(backend="mink"))
        direct.reset(start)
        targets = direct.site_positions()
        targets[6:] += rng.normal(0, 0.05, (6, 3))  # right hand only: limits become active
        direct.solve(targets, start)
        ref.solve(targets, start)
        assert np.all(direct.q >= lo - 1e-9) and np.all(direct.q <= hi + 1e-9)
        # tol[any-x86]: the left hand's targets are met: its step is 0 up to round-off ≪ 1e-9
        np.testing.assert_allclose(direct.q[:27], start[:27], atol=1e-9)  # left: nothing to do
        # tol[same-machine]: cond~1e14 QP, two solvers: sites agree to ~1e-6 m (see above), at the bound
        np.testing.assert_allclose(direct.site_positions(), ref.site_positions(), atol=1e-6)
        # tol[same-machine]: null space of a cond~1e14 QP is set by round-off; bound measured here
        np.testing.assert_allclose(direct.q, ref.q, atol=1e-4)


def test_hand_qp_layouts_split_the_hands_model_into_two_mirrored_problems():
    """The per-hand split both the CPU and the batched prior read: the two hands' dofs partition
    the model's, each tracks its own six targets with IKConfig's weights, each coupling row is one
    finger's q_J1 − q_J2 (so A·q = 0 exactly when J1 = J2), and the step box contains Δq = 0."""
    model = ik_hands_model()
    config = IKConfig()
    left, right = hand_qp_layouts(model, config)
    assert sorted(np.concatenate([left.dofs, right.dofs])) == list(range(model.nv))
    for hand, side in ((left, "lh_"), (right, "rh_")):
        assert all(model.joint(model.dof_jntid[d]).name.startswith(side) for d in hand.dofs)
        assert [TARGET_SITES[r][:3] for r in hand.site_rows] == [side] * 6
        np.testing.assert_array_equal(hand.weights[:3], config.wrist_cost)
        np.testing.assert_array_equal(hand.weights[3:], config.fingertip_cost)
        np.testing.assert_array_equal(np.sort(hand.coupling, axis=1)[:, [0, -1]], [[-1.0, 1.0]] * 4)
        assert np.count_nonzero(hand.coupling) == 8
        q = _random_q(model, np.random.default_rng(7), 0.2)[hand.dofs]
        # tol[any-x86]: J1 = J2 copied: a − a = 0 exactly
        np.testing.assert_allclose(hand.coupling @ q, 0.0, atol=1e-12)  # _random_q keeps J1 = J2
        lower, upper = hand.step_box(q, config.limit_gain)
        assert np.all(lower <= 0.0) and np.all(upper >= 0.0)
        # tol[any-x86]: q + (lo − q) = lo to 1 ulp (limit_gain 1); rtol 1e-7 ≫ that
        np.testing.assert_allclose((q + lower)[hand.limited], hand.lo[hand.limited])
    assert len(left.dofs) == len(right.dofs)


def test_site_positions_are_those_of_the_current_solution():
    """A direct step leaves the new q's kinematics for later (a closed-loop step never reads them);
    whatever reads the solution sees the frames of that q, never the previous one's."""
    model = ik_hands_model()
    data = mujoco.MjData(model)
    sites = [model.site(s).id for s in TARGET_SITES]
    ik = IKPrior()
    mujoco.mj_kinematics(model, ik.configuration.data)
    targets = ik.site_positions() + 0.01
    for _ in range(3):  # open loop: each step starts from the previous one's solution
        ik.solve(targets)
        data.qpos[:] = ik.q
        mujoco.mj_kinematics(model, data)
        np.testing.assert_array_equal(ik.site_positions(), data.site_xpos[sites])
    before = ik.q
    ik.solve(targets)
    assert np.abs(ik.q - before).max() > 0  # the last step moved, so stale frames would differ
    data.qpos[:] = ik.q
    mujoco.mj_kinematics(model, data)
    np.testing.assert_array_equal(ik.site_positions(), data.site_xpos[sites])
