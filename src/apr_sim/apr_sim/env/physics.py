"""The physics behind a piano env: one small interface, one implementation per engine.

The task (action mapping, key states, rewards, Φ, observation, termination) is written once, in
``env.action`` / ``piano_state`` / ``reward`` / ``observation`` and ``apr_hand.features``; what an
engine adds is only this: the state arrays the task reads and writes, a control step, a reset,
and the one world query whose answer depends on the engine's geometry (do the forearms touch).

* ``MujocoPhysics``: one world, MuJoCo C in float64 (``PianoEnv``); numpy views of ``MjData``.
* ``apr_sim.batched.warp_physics.WarpPhysics``: N worlds, MuJoCo Warp in float32
  (``WarpPianoEnv``); torch views of Warp's arrays on the device.

The arrays are live views, read after ``step`` / ``forward`` and written before them, with a
leading world axis for a batch: ``qpos`` (…, nq), ``qvel`` (…, nv), ``ctrl`` (…, nu),
``site_xpos`` (…, nsite, 3).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import mujoco
import numpy as np


@runtime_checkable
class Physics(Protocol):
    """What a piano env needs of its engine (module docstring)."""

    n_substeps: int
    qpos: Any
    qvel: Any
    ctrl: Any
    site_xpos: Any

    def step(self) -> None:
        """``n_substeps`` physics steps with ``ctrl``, then the kinematics (sites, geoms) at the new
        ``qpos``: the task reads positions of the state it scores."""
        ...

    def reset(self, rows: Any = None) -> None:
        """The model's default state (keys and pedal up, zero velocity), every world or ``rows``."""
        ...

    def forward(self) -> None:
        """Bring what is derived from ``qpos`` up to date after writing it (at reset)."""
        ...

    def forearms_collide(self) -> Any:
        """Whether a left and a right forearm collision geom overlap: a bool, or (N,) bools."""
        ...


class MujocoPhysics:
    """One world in MuJoCo C (float64): ``PianoEnv``'s engine.

    ``forearm_geoms`` (left ids, right ids): the geoms ``forearms_collide`` tests, by the exact
    signed distance of their convex hulls (``mj_geomDistance``), after a bounding-sphere filter
    that never changes the answer.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        n_substeps: int,
        forearm_geoms: tuple[tuple[int, ...], tuple[int, ...]],
    ):
        if n_substeps < 1:
            raise ValueError(f"n_substeps must be >= 1, got {n_substeps}")
        self.model, self.data, self.n_substeps = model, data, n_substeps
        # Views of MjData's buffers, made once (MjData's attributes build a new array per access).
        self.qpos, self.qvel, self.ctrl = data.qpos, data.qvel, data.ctrl
        self.site_xpos, self.geom_xpos = data.site_xpos, data.geom_xpos
        left, right = forearm_geoms
        self._forearm_geoms = np.array([*left, *right], dtype=np.int64)
        # (row of geom a, row of geom b in _forearm_geoms, the ids, and the squared centre distance
        # within which their bounding spheres touch); a few pairs, so plain Python floats
        self._pairs = [
            (i, len(left) + j, int(a), int(b), float((model.geom_rbound[a] + model.geom_rbound[b]) ** 2))
            for i, a in enumerate(left)
            for j, b in enumerate(right)
        ]
        self._fromto = np.zeros(6)

    def step(self) -> None:
        mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)  # one call: the same loop in C
        # mj_step leaves site positions at the last substep's start: bring them to the new qpos
        mujoco.mj_kinematics(self.model, self.data)

    def reset(self, rows: Any = None) -> None:
        if rows is not None:
            raise ValueError("MujocoPhysics holds one world: reset() takes no rows")
        mujoco.mj_resetData(self.model, self.data)

    def forward(self) -> None:
        mujoco.mj_forward(self.model, self.data)

    def forearms_collide(self) -> bool:
        pos = self.geom_xpos[self._forearm_geoms].tolist()
        for i, j, a, b, reach_sq in self._pairs:
            (xa, ya, za), (xb, yb, zb) = pos[i], pos[j]
            if (xa - xb) ** 2 + (ya - yb) ** 2 + (za - zb) ** 2 >= reach_sq:
                continue  # spheres apart → geoms apart (mj_geomDistance on meshes is the cost)
            if mujoco.mj_geomDistance(self.model, self.data, a, b, 0.01, self._fromto) < 0:
                return True
        return False
