"""WarpPhysics: N piano worlds in MuJoCo Warp, behind ``apr_sim.env.physics.Physics``.

What it adds over ``MujocoPhysics`` is only the engine: float32 state on a device, exposed as torch
views of Warp's arrays (no copy), a whole control step recorded as one CUDA graph on a GPU, and a
forearm test the batch can run without a per-world loop (oriented bounding boxes: the forearm
mesh's box and the box geom; ``MujocoPhysics`` measures the mesh's convex hull, so this one is
conservative: a collision here may be a near miss there).
"""

from __future__ import annotations

import contextlib
from typing import Any

import mujoco
import torch

from apr_sim.batched.obb import boxes_overlap

NCONMAX = 96
"""Contacts allocated per world (a Stan_1 episode peaks at 27 after a control step)."""
NJMAX = 768
"""Constraint rows allocated per world (the same episode peaks at 243)."""


class WarpBackendError(RuntimeError):
    """MuJoCo Warp is missing or the requested device cannot run it."""


def import_warp():
    """(warp, mujoco_warp), or a WarpBackendError naming the install."""
    try:
        import mujoco_warp as mjw
        import warp as wp
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise WarpBackendError(
            "the warp env backend needs mujoco-warp and warp-lang (pip install mujoco-warp==4.0.0)"
        ) from exc
    return wp, mjw


def warp_device_name(device: torch.device | str) -> str:
    """Warp's name for a torch device: ``cpu`` or ``cuda:N``."""
    device = torch.device(device)
    if device.type == "cuda":
        return f"cuda:{device.index or 0}"
    if device.type == "cpu":
        return "cpu"
    raise WarpBackendError(f"device {device} cannot run MuJoCo Warp: use cpu or cuda")


class WarpPhysics:
    """``num_worlds`` copies of ``model`` on ``device`` (module docstring). ``graph``: record the
    control step as a CUDA graph (default: on a CUDA device)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        num_worlds: int,
        n_substeps: int,
        forearm_geoms: tuple[tuple[int, ...], tuple[int, ...]],
        device: torch.device | str = "cpu",
        graph: bool | None = None,
    ):
        if n_substeps < 1:
            raise ValueError(f"n_substeps must be >= 1, got {n_substeps}")
        self._wp, self._mjw = wp, mjw = import_warp()
        self.device = torch.device(device)
        self.wp_device = warp_device_name(self.device)
        self.model, self.num_worlds, self.n_substeps = model, num_worlds, n_substeps
        with wp.ScopedDevice(self.wp_device):
            self._m = mjw.put_model(model)
            data = mujoco.MjData(model)
            self._d = mjw.put_data(model, data, nworld=num_worlds, nconmax=NCONMAX, njmax=NJMAX)
        t, d = wp.to_torch, self._d
        self.qpos, self.qvel, self.ctrl = t(d.qpos), t(d.qvel), t(d.ctrl)
        self.site_xpos, self.geom_xpos, self.geom_xmat = t(d.site_xpos), t(d.geom_xpos), t(d.geom_xmat)
        f32 = dict(dtype=torch.float32, device=self.device)
        self._forearm = []
        for side_geoms in forearm_geoms:  # each box: (centre offset, half-size) in the geom's frame
            aabb = model.geom_aabb[list(side_geoms)]
            self._forearm.append(
                (
                    torch.as_tensor(side_geoms, device=self.device),
                    torch.as_tensor(aabb[:, :3], **f32),
                    torch.as_tensor(aabb[:, 3:], **f32),
                )
            )
        self._graph = None
        if (self.device.type == "cuda") if graph is None else graph:
            self._capture_graph()

    def step(self) -> None:
        with self.on_warp():
            if self._graph is None:
                self._run_physics()
            else:
                self._wp.capture_launch(self._graph)

    def reset(self, rows: Any = None) -> None:
        if rows is None:
            rows = torch.ones(self.num_worlds, dtype=torch.bool, device=self.device)
        with self.on_warp():
            self._mjw.reset_data(self._m, self._d, reset=self._wp.from_torch(rows.to(torch.int32)))

    def forward(self) -> None:
        with self.on_warp():
            self._mjw.kinematics(self._m, self._d)

    def forearms_collide(self) -> torch.Tensor:
        """(N,) bool: a left and a right forearm box overlap."""
        (ga, ca, ha), (gb, cb, hb) = self._forearm
        rot_a, rot_b = self.geom_xmat[:, ga], self.geom_xmat[:, gb]  # (N, k, 3, 3)
        cen_a = self.geom_xpos[:, ga] + (rot_a @ ca.unsqueeze(-1)).squeeze(-1)
        cen_b = self.geom_xpos[:, gb] + (rot_b @ cb.unsqueeze(-1)).squeeze(-1)
        n, ka, kb = cen_a.shape[0], cen_a.shape[1], cen_b.shape[1]

        def pairs(x: torch.Tensor, side: int) -> torch.Tensor:  # (N, k, ...) -> (N, ka, kb, ...)
            x = x.unsqueeze(2) if side == 0 else x.unsqueeze(1)
            return x.expand(n, ka, kb, *x.shape[3:])

        hit = boxes_overlap(
            pairs(cen_a, 0), pairs(rot_a, 0), pairs(ha.expand(n, -1, -1), 0),
            pairs(cen_b, 1), pairs(rot_b, 1), pairs(hb.expand(n, -1, -1), 1),
        )  # fmt: skip
        return hit.flatten(1).any(-1)

    def close(self) -> None:
        self._graph = None

    @contextlib.contextmanager
    def on_warp(self):
        """Warp launches on this device, ordered after the torch work already queued and before
        the torch work that follows (Warp and torch run on different CUDA streams and share these
        arrays: without the two waits a torch read could overtake a Warp write). No host sync: the
        streams wait on each other's events. A no-op ordering on the CPU."""
        wp = self._wp
        with wp.ScopedDevice(self.wp_device):
            if self.device.type != "cuda":
                yield
                return
            torch_stream = wp.stream_from_torch(torch.cuda.current_stream(self.device))
            warp_stream = wp.get_stream(self.wp_device)
            warp_stream.wait_stream(torch_stream)
            yield
            torch_stream.wait_stream(warp_stream)

    def _run_physics(self) -> None:
        for _ in range(self.n_substeps):
            self._mjw.step(self._m, self._d)
        # sites at the new qpos, as MujocoPhysics' mj_kinematics
        self._mjw.kinematics(self._m, self._d)

    def _capture_graph(self) -> None:
        """Compile every kernel (one real control step), then record the control step into a CUDA
        graph: a whole control step becomes one launch. The env resets the state before any use."""
        with self.on_warp():
            self._run_physics()
            with self._wp.ScopedCapture() as capture:
                self._run_physics()
        self._graph = capture.graph
