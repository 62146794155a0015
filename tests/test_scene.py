"""Tests of apr_sim.world.scene on the real MuJoCo model: dims, order, key physics, sustain, collisions."""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest
from apr_hand.spec import ACTUATORS, ARM_JOINTS, FOREARM_JOINTS, PREFIX, SIDES, prefixed
from apr_sim.world import piano_geometry as pg
from apr_sim.world.env_model import PhysicsConfig, env_model
from apr_sim.world.forearm import FOREARM_SLIDES
from apr_sim.world.scene import (
    N_SUBSTEPS,
    build_scene_spec,
    key_activations,
    key_states,
    scene_index,
    scene_model,
    sustain_activation,
    sustain_state,
)
from conftest import skip_unless_ci

from apr_hand import assets


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return scene_model()


@pytest.fixture
def data(model) -> mujoco.MjData:
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    return d


def _step(model, data, n: int) -> None:
    for _ in range(n):
        mujoco.mj_step(model, data)


def test_dimensions_and_action_order(model) -> None:
    assert model.opt.timestep == 0.005 and N_SUBSTEPS == 10
    assert model.nq == model.nv == 88 + 1 + 2 * 27 and model.nu == 47
    names = [model.actuator(i).name for i in range(model.nu)]
    assert names == prefixed("left", ACTUATORS) + prefixed("right", ACTUATORS) + ["A_sustain"]
    idx = scene_index(model)
    assert idx.actuator_ids.tolist() == list(range(47))  # data.ctrl[:] = action works directly
    assert idx.key_qpos.tolist() == list(range(88)) and idx.sustain_qpos == 88
    for s in SIDES:
        jn = [model.joint(int(j)).name for j in model.dof_jntid[idx.arm_dof[s]]]
        assert jn == [PREFIX[s] + j for j in ARM_JOINTS]
    np.testing.assert_allclose(model.actuator_ctrlrange[46], [0.0, 1.0])  # tol[any-x86]: MJCF literals: exact
    assert scene_index(model) is idx  # cached


def test_keys_match_geometry(model, data) -> None:
    idx = scene_index(model)
    # tol[any-x86] (block): MJCF written from piano_geometry, compiled in float64; rest-pose FK ~1e-16 ≪ 1e-9
    np.testing.assert_allclose(model.jnt_range[idx.key_joint_ids], np.c_[np.zeros(88), pg.KEY_MAX_ANGLES])
    np.testing.assert_allclose(model.jnt_axis[idx.key_joint_ids], np.tile([0, 1, 0], (88, 1)))
    # Hinge on the back edge; geom top-face centre where piano_geometry says.
    np.testing.assert_allclose(data.xanchor[idx.key_joint_ids][:, 0], pg.HINGE_X)
    g = idx.key_geom_ids
    top = data.geom_xpos[g] + np.c_[np.zeros((88, 2)), model.geom_size[g, 2]]
    np.testing.assert_allclose(top, pg.KEY_CENTERS, atol=1e-9)
    np.testing.assert_allclose(2 * model.geom_size[g, 0], pg.KEY_LENGTHS)
    np.testing.assert_allclose(2 * model.geom_size[g, 1], pg.KEY_WIDTHS)
    np.testing.assert_allclose(model.body_mass[model.geom_bodyid[g]], pg.KEY_MASSES)


def _gravity_torque() -> np.ndarray:
    """Torque of gravity about each key hinge at rest (pushes the front down: +angle)."""
    return pg.KEY_MASSES * 9.81 * pg.KEY_LENGTHS / 2


def test_keys_rest_up_with_hands_holding_still(model, data) -> None:
    _step(model, data, 200)  # 1 s, zero control: hands hold their mount pose
    idx = scene_index(model)
    assert not key_activations(model, data).any()
    assert key_states(model, data).max() < 0.01
    assert np.abs(data.qpos[idx.key_qpos]).max() < np.deg2rad(0.1)  # on the lower stop
    assert data.ncon == 0


def test_every_key_full_travel_activates_half_does_not(model, data) -> None:
    idx = scene_index(model)
    k = model.jnt_stiffness[idx.key_joint_ids]
    ref = model.qpos_spring[idx.key_qpos]
    # Push all 88 hinges far past full travel: each stops at its limit and activates.
    data.qfrc_applied[idx.key_dof] = 1.0
    _step(model, data, 100)
    q = data.qpos[idx.key_qpos]
    assert key_activations(model, data).all()
    # tol[any-x86]: pushed past the stop: the state clips to exactly 1 (penetration ≫ round-off)
    np.testing.assert_allclose(key_states(model, data), 1.0)
    assert np.all(q < pg.KEY_MAX_ANGLES + np.deg2rad(0.5))  # the hard stop holds
    # Front edge dropped by the key's travel (box front-top corner, world z).
    g = idx.key_geom_ids
    corner_local = np.c_[model.geom_size[g, 0], np.zeros(88), model.geom_size[g, 2]]
    corner = data.geom_xpos[g] + np.einsum("kij,kj->ki", data.geom_xmat[g].reshape(-1, 3, 3), corner_local)
    # tol[any-x86]: physical: contact-stop penetration within 1.5 mm
    np.testing.assert_allclose(pg.KEY_CENTERS[:, 2] - corner[:, 2], pg.KEY_TRAVELS, atol=0.0015)
    # Hold each key at half travel (spring balances applied + gravity torque): none activates.
    half = pg.KEY_MAX_ANGLES / 2
    data.qfrc_applied[idx.key_dof] = k * (half - ref) - _gravity_torque() * np.cos(half)
    _step(model, data, 300)
    # tol[any-x86]: physical: the spring/force balance holds the keys at half travel ± 5 %
    np.testing.assert_allclose(key_states(model, data), 0.5, atol=0.05)
    assert not key_activations(model, data).any()
    # Release: springs bring every key back up.
    data.qfrc_applied[:] = 0
    _step(model, data, 200)
    assert key_states(model, data).max() < 0.01


def test_sustain_pedal_follows_action_within_one_control_step(model, data) -> None:
    assert not sustain_activation(model, data) and sustain_state(model, data) == 0.0
    data.ctrl[46] = 1.0
    _step(model, data, N_SUBSTEPS)
    assert sustain_activation(model, data) and sustain_state(model, data) > 0.95
    data.ctrl[46] = 0.3
    _step(model, data, N_SUBSTEPS)
    assert not sustain_activation(model, data)
    # tol[any-x86]: physical: the pedal servo settles within ±0.05 in one control step
    assert sustain_state(model, data) == pytest.approx(0.3, abs=0.05)
    data.ctrl[46] = 0.0
    _step(model, data, N_SUBSTEPS)
    assert sustain_state(model, data) < 0.05


def _hand_contacts(model, data) -> set[tuple[str, str]]:
    out = set()
    for c in data.contact[: data.ncon]:
        b1, b2 = (model.body(model.geom_bodyid[g]).name for g in c.geom)
        out.add((b1[:3] if b1[:3] in ("lh_", "rh_") else b1, b2[:3] if b2[:3] in ("lh_", "rh_") else b2))
    return out


def test_hand_lowered_onto_keys_presses_them(model, data) -> None:
    """Hands collide with keys: dropping the right forearm to its lowest presses keys down."""
    idx = scene_index(model)
    act_tz = idx.hand_actuators["right"][ACTUATORS.index("A_forearm_tz")]
    data.ctrl[act_tz] = model.actuator_ctrlrange[act_tz, 0]
    _step(model, data, 200)
    # The flat hand's palm and fingers rest on (and push down) the black keys under them.
    pressed = np.flatnonzero(key_states(model, data) > 0.1)
    assert pressed.size >= 3
    assert pg.KEY_CENTERS[pressed, 1].min() > 0  # only under the right hand (y > 0)
    pairs = _hand_contacts(model, data)
    assert any("rh_" in p and any(b.startswith("key_") for b in p) for p in pairs)
    assert not any("lh_" in p for p in pairs)


def test_hands_pass_through_each_other(model, data) -> None:
    idx = scene_index(model)
    ty_l = idx.hand_actuators["left"][ACTUATORS.index("A_forearm_ty")]
    data.ctrl[ty_l] = 0.3  # left mount at y = −0.15 + 0.3: overlapping the right hand
    _step(model, data, 200)
    assert data.qpos[idx.arm_qpos["left"][1]] > 0.25
    assert not any({"lh_", "rh_"} <= set(p) for p in _hand_contacts(model, data))


@pytest.mark.parametrize("slides", FOREARM_SLIDES)
def test_all_88_keys_reachable(slides) -> None:
    """For every key, forearm slides within the world's ranges put a fingertip on it (hover and
    fully pressed), under either slide option."""
    model = env_model(PhysicsConfig(forearm_slides=slides))
    idx = scene_index(model)
    d = mujoco.MjData(model)
    flex = {"FFJ3": 0.6, "MFJ3": 0.6, "FFJ2": 0.7, "MFJ2": 0.7}  # fingertips below the slides' 4 cm
    for s in SIDES:
        for j, v in flex.items():
            d.qpos[model.jnt_qposadr[model.joint(PREFIX[s] + j).id]] = v
    mujoco.mj_kinematics(model, d)
    slide_range = {s: model.jnt_range[[model.joint(PREFIX[s] + j).id for j in FOREARM_JOINTS]] for s in SIDES}
    tips0 = {s: d.site_xpos[idx.fingertip_sites[i, 2]].copy() for i, s in enumerate(SIDES)}  # middle
    for key in range(88):
        target = np.array(pg.press_point(key))
        ok = False
        for s in SIDES:
            for depth in (0.0, pg.key_travel(key)):
                slide = target - np.array([0, 0, depth]) - tips0[s]
                lo, hi = slide_range[s].T
                if not np.all((slide >= lo) & (slide <= hi)):
                    break
                q = d.qpos.copy()
                d.qpos[idx.arm_qpos[s][:3]] = slide
                mujoco.mj_kinematics(model, d)
                tip = d.site_xpos[idx.fingertip_sites[SIDES.index(s), 2]]
                assert pg.key_at(tip[0], tip[1]) == key
                d.qpos[:] = q
            else:
                ok = True
        assert ok, f"key {key} out of reach of both hands"


def test_offscreen_render(model, data) -> None:
    try:
        renderer = mujoco.Renderer(model, 48, 64)
    except Exception as exc:  # no GL backend on this machine
        skip_unless_ci(f"no offscreen GL: {exc}")
    with renderer:
        renderer.update_scene(data, camera="player")
        img = renderer.render()
    assert img.shape == (48, 64, 3) and img.std() > 5


def test_missing_assets_give_clear_error(monkeypatch, tmp_path) -> None:
    monkeypatch.setattr(assets, "_robopianist_root", lambda: None)
    monkeypatch.setenv("MENAGERIE_ROOT", str(tmp_path))
    with pytest.raises(assets.AssetsNotFoundError, match="robopianist==1.0.10"):
        build_scene_spec()


def test_scene_spec_options() -> None:
    spec = build_scene_spec(shadows=True, floor=False)
    m = spec.compile()
    assert m.light_castshadow.any() and m.vis.quality.shadowsize > 0
    assert not any(m.geom(i).name == "floor" for i in range(m.ngeom))
    assert copy.deepcopy(m).nq == 143


def test_fingertip_capsules_replace_distal_meshes() -> None:
    m = build_scene_spec(fingertip_capsules=True).compile()
    for side in SIDES:
        for body in ("thdistal", "ffdistal", "lfdistal"):
            b = m.body(PREFIX[side] + body).id
            colliders = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b and m.geom_contype[g]]
            assert [m.geom_type[g] for g in colliders] == [mujoco.mjtGeom.mjGEOM_CAPSULE]
    assert m.nq == 143 and m.nu == 47


def test_building_the_models_warns_of_nothing(capfd) -> None:
    """Each hand is attached under its side prefix: MuJoCo's "empty prefix" warning (a Python
    UserWarning plus a line on the console) must not come back, and the MJCF names survive."""
    import warnings

    from apr_hand.model import build_hands_spec
    from apr_sim.world.env_model import build_env_spec

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        models = [build_env_spec().compile(), build_hands_spec().compile(), build_scene_spec().compile()]
    out, err = capfd.readouterr()
    assert "WARNING" not in out + err, out + err
    for m in models:
        for side in SIDES:
            names = prefixed(side, ARM_JOINTS)
            assert all(m.joint(n).id >= 0 for n in names)
            assert all(m.actuator(n).id >= 0 for n in prefixed(side, ACTUATORS))
        assert m.ntendon == 8 and m.nmesh == 26 and m.nmat >= 6  # 4 coupled fingers a hand, meshes per hand
