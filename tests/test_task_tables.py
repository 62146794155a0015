"""The task's tables (apr_sim.env.task_tables): what PianoEnv steps with and the Warp env copies,
public and consistent; and the batched backend reads no private attribute of another class."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
from apr_hand.spec import ACTION_DIM, NUM_HAND_ACTUATORS
from apr_sim.env.piano_env import PianoEnv
from apr_sim.world.songs import goal_window

REPO = Path(__file__).resolve().parents[1]


def test_tables_and_layout_are_what_the_env_steps_with():
    env = PianoEnv("c_major_scale")
    tables, layout, cfg = env.tables, env.layout, env.config
    t_max = tables.num_steps
    assert tables.goal.shape == (t_max, 89) and tables.targets.shape == (t_max, 12, 3)
    assert tables.goal_windows.dtype == np.float32 and tables.goal_windows.shape[0] == t_max
    for t in (0, t_max // 2, t_max - 1):
        np.testing.assert_array_equal(
            tables.goal_windows[t], goal_window(tables.goal, t, cfg.lookahead).ravel()
        )
        np.testing.assert_array_equal(tables.ik_targets()[t], tables.ik_target(t))
    np.testing.assert_array_equal(tables.ik_target(t_max - 1), tables.targets[-1])  # held at the end
    assert layout.act_ids.shape == (ACTION_DIM,) and layout.residual_gain.shape == (NUM_HAND_ACTUATORS,)
    assert layout.arm_qpos.shape == (54,) and layout.hand_qpos.shape == (2, 24)
    assert np.all(layout.key_on_angle < layout.key_max_angles) and np.all(layout.ctrl_lo < layout.ctrl_hi)
    assert all(len(g) > 0 for g in layout.forearm_geoms)
    stops = [s.stop for s in layout.obs_slices.values()]
    assert stops[-1] == env.frame_dim and stops == sorted(stops)
    # the start pose lies within the arms' joint ranges where they are limited
    q0 = env.start_pose()
    lo, hi = env.model.jnt_range[layout.arm_joint_ids].T
    limited = env.model.jnt_limited[layout.arm_joint_ids].astype(bool)
    assert np.all((q0 >= lo - 1e-9) | ~limited) and np.all(
        (q0 <= hi + 1e-9) | ~limited
    )  # tol[any-x86]: a QP's slack


def test_batched_backend_reads_no_private_attribute_of_another_class():
    wrong = []
    for path in sorted((REPO / "src/apr_sim/apr_sim/batched").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.Attribute)
                and node.attr.startswith("_")
                and not node.attr.startswith("__")
            ):
                owner = node.value
                if not (isinstance(owner, ast.Name) and owner.id in ("self", "cls", "wp", "mjw")):
                    wrong.append(f"{path.name}:{node.lineno} .{node.attr}")
    assert not wrong, wrong
