"""The view model a headset page draws the sim from (apr_sim.serve.sim_view): exact geom poses from
the published joint states, and the placement that inverts the mirror's calibration."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
from apr_hand.spec import SIDES
from apr_sim.serve.mirror_calibration import Calibration, keyboard_offset
from apr_sim.serve.sim_view import forward_kinematics, placement, view_model
from apr_sim.world.env_model import env_model
from apr_sim.world.scene import scene_index


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return env_model()


def test_the_view_model_is_json_and_covers_both_hands_and_every_key(model):
    view = json.loads(json.dumps(view_model(model)))  # what travels to the page
    kinds = [b["kind"] for b in view["boxes"]]
    assert kinds.count("key") == 88
    assert kinds.count("left") == kinds.count("right") == 38  # each hand's collision geoms
    for i, body in enumerate(view["bodies"]):
        assert body["parent"] < i  # parents first: one pass of forward kinematics
    assert all(min(b["half"]) >= 0 for b in view["boxes"])


def test_forward_kinematics_equals_mujoco_for_any_joint_state(model):
    """Every box's centre and orientation from the 2 × 27 arm joints and 88 key angles equals
    MuJoCo's geom pose (geom_xpos + geom_xmat · aabb centre, geom_xmat)."""
    view = view_model(model)
    idx = scene_index(model)
    data = mujoco.MjData(model)
    geoms = [g for g in range(model.ngeom)
             if model.body(model.geom_bodyid[g]).name.startswith("key_")
             or (model.body(model.geom_bodyid[g]).name[:3] in ("lh_", "rh_")
                 and (model.geom_contype[g] or model.geom_conaffinity[g]))]  # fmt: skip
    assert len(geoms) == len(view["boxes"])
    rng = np.random.default_rng(0)
    lo, hi = model.jnt_range.T
    for _ in range(3):
        for j in range(model.njnt):  # every joint of the scene is a slide or a hinge: one qpos each
            a, b = (lo[j], hi[j]) if model.jnt_limited[j] else (-0.5, 0.5)
            data.qpos[model.jnt_qposadr[j]] = rng.uniform(a, b)
        mujoco.mj_kinematics(model, data)
        arm_q = {s: data.qpos[idx.arm_qpos[s]] for s in SIDES}
        centres, quats = forward_kinematics(view, arm_q, data.qpos[idx.key_qpos])
        want_centres = np.array([data.geom_xpos[g] + data.geom_xmat[g].reshape(3, 3) @ model.geom_aabb[g, :3]
                                 for g in geoms])  # fmt: skip
        want_rot = np.array([data.geom_xmat[g].reshape(3, 3) for g in geoms])
        got_rot = np.empty((len(geoms), 9))
        for i, q in enumerate(quats):
            mujoco.mju_quat2Mat(got_rot[i], q)
        # tol[any-x86]: the same float64 operations in another order: round-off, ≪ 1e-9 m
        np.testing.assert_allclose(centres, want_centres, atol=1e-9)
        # tol[any-x86]: rotation matrices from the same quaternions, round-off
        np.testing.assert_allclose(got_rot.reshape(-1, 3, 3), want_rot, atol=1e-9)


def test_placement_inverts_the_calibration_at_the_midpoint():
    """A sim point's displacement from the hands' mean rest wrist maps back to the same tracking-frame
    displacement the calibration turns into forearm motion: the placement is its inverse."""
    rng = np.random.default_rng(1)
    wrists = {"left": np.array([0.3, 0.2, 1.0]), "right": np.array([0.35, -0.15, 1.02])}
    cal = Calibration.from_wrists(wrists)
    sim_wrists = {"left": np.array([0.6, -0.3, 0.2]), "right": np.array([0.6, 0.3, 0.2])}
    for scale in (1.0, 1.5):
        place = placement(cal, sim_wrists, scale)
        x_mid = np.mean(list(sim_wrists.values()), axis=0)
        p_mid = np.mean(list(wrists.values()), axis=0)
        np.testing.assert_allclose(place[:3, :3] @ x_mid + place[:3, 3], p_mid)  # tol[any-x86]: round-off
        for _ in range(3):
            move = rng.normal(0, 0.02, 3)  # the player's wrist moves this much (tracking frame)
            slide = keyboard_offset(move, cal.heading, scale)  # what the mirror moves the forearm by
            # the placement sends the sim's displacement back to the player's
            np.testing.assert_allclose(place[:3, :3] @ slide, move, atol=1e-12)  # tol[any-x86]: round-off
    with pytest.raises(ValueError, match="scale"):
        placement(cal, sim_wrists, 0.0)
