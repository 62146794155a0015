"""Thumb heuristic demo: human thumb curl / oppose / spread -> retargeted Shadow thumb, as PNGs.

    MUJOCO_GL=egl python -m apr_retarget.thumb_demo --out DIR

Writes DIR/thumb_joint_curves.png (THJ5..THJ1 along each motion, and the thumb-tip displacement of
the human hand vs the Shadow hand in the palm frame with their cosine similarity) and
DIR/thumb_<motion>.png (three key poses: the human skeleton next to an offscreen MuJoCo render of
the Shadow right hand posed with the retargeted angles, seen from the same camera).
"""

from __future__ import annotations

import argparse
import copy
from collections.abc import Callable
from pathlib import Path

import mujoco
import numpy as np
from apr_hand.model import arm_qpos_addresses, hands_model
from apr_hand.openxr import JOINT_INDEX, LONG_FINGER_CHAINS, THUMB_CHAIN
from apr_hand.spec import HAND_JOINTS

from apr_retarget.retarget import retarget
from apr_retarget.synthetic_hand import HumanPose, canonical_skeleton

MOTIONS: dict[str, Callable[[float], HumanPose]] = {
    "curl": lambda s: HumanPose(thumb_curl=np.array([0.8 * s, 1.0 * s])),
    "oppose": lambda s: HumanPose(thumb_oppose=0.9 * s),
    "spread": lambda s: HumanPose(thumb_spread=0.5 * s),
}
THUMB_JOINTS = ("THJ5", "THJ4", "THJ3", "THJ2", "THJ1")
TIP = 0.026  # m along the thdistal body: the Shadow thumb tip used for the displacement


def motion_angles(motion: str, steps: int = 21) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s (steps,), human skeletons (steps, 26, 3) in the canonical palm frame, Shadow q (steps, 24))."""
    s = np.linspace(0.0, 1.0, steps)
    skel = np.concatenate([canonical_skeleton(MOTIONS[motion](x), 1) for x in s])
    return s, skel, retarget(skel, "right")


class ShadowPoser:
    """Poses the right hand of ``hands_model()`` and reports palm-frame points / renders it."""

    def __init__(self) -> None:
        self.model = copy.copy(hands_model())  # a copy: brighter headlight, the cached model untouched
        self.model.vis.headlight.ambient[:] = 0.45
        self.model.vis.headlight.diffuse[:] = 0.7
        self.data = mujoco.MjData(self.model)
        self.adr = arm_qpos_addresses(self.model, "right")[3:]

    def pose(self, q24: np.ndarray) -> None:
        self.data.qpos[:] = self.model.qpos0
        self.data.qpos[self.adr] = q24
        mujoco.mj_forward(self.model, self.data)

    def palm(self) -> tuple[np.ndarray, np.ndarray]:
        b = self.data.body("rh_palm")
        return b.xpos.copy(), b.xmat.reshape(3, 3).copy()

    def thumb_tip_in_palm(self, q24: np.ndarray) -> np.ndarray:
        self.pose(q24)
        x, r = self.palm()
        d = self.data.body("rh_thdistal")
        return r.T @ (d.xpos + d.xmat.reshape(3, 3) @ [0, 0, TIP] - x)

    def camera(self, view_local: np.ndarray) -> mujoco.MjvCamera:
        """Free camera on the palm, looking along ``view_local`` (palm frame)."""
        x, r = self.palm()
        v = r @ (view_local / np.linalg.norm(view_local))
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = x + r @ [0.01, -0.01, 0.06]
        cam.distance = 0.26
        cam.azimuth = float(np.degrees(np.arctan2(v[1], v[0])))
        cam.elevation = float(np.degrees(np.arcsin(v[2])))
        return cam


VIEW = np.array([-0.55, 0.75, -0.35])  # from the palmar, thumb side, slightly distal


def _draw_skeleton(ax, skel: np.ndarray, poser: ShadowPoser, cam: mujoco.MjvCamera) -> None:
    """Human skeleton (canonical frame) drawn in the world at the Shadow palm, seen like ``cam``."""
    x, r = poser.palm()
    world = skel @ r.T + x
    chains = [(JOINT_INDEX["wrist"], JOINT_INDEX["palm"])]
    for c in LONG_FINGER_CHAINS.values():
        chains += list(zip(c[:-1], c[1:], strict=True))
    thumb = list(zip(THUMB_CHAIN[:-1], THUMB_CHAIN[1:], strict=True))
    for a, b in chains + thumb + [(JOINT_INDEX["wrist"], THUMB_CHAIN[0])]:
        color = "tab:red" if (a, b) in thumb else "0.3"
        ax.plot(*world[[a, b]].T, color=color, lw=3 if color == "tab:red" else 1.5)
    ax.scatter(*world.T, s=6, color="k")
    centre = cam.lookat
    span = 0.08
    ax.set_xlim(centre[0] - span, centre[0] + span)
    ax.set_ylim(centre[1] - span, centre[1] + span)
    ax.set_zlim(centre[2] - span, centre[2] + span)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=-cam.elevation, azim=cam.azimuth + 180.0)
    ax.set_axis_off()


def write_demo(out: Path, size: int = 360) -> dict[str, float]:
    """Write the PNGs; returns the human/Shadow tip-displacement cosine per motion."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    poser = ShadowPoser()
    idx = [HAND_JOINTS.index(j) for j in THUMB_JOINTS]
    cosines: dict[str, float] = {}
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    for col, motion in enumerate(MOTIONS):
        s, skel, q = motion_angles(motion)
        human = skel[:, JOINT_INDEX["thumb_tip"]] - skel[0, JOINT_INDEX["thumb_tip"]]
        shadow = np.array([poser.thumb_tip_in_palm(x) for x in q])
        shadow -= shadow[0]
        cosines[motion] = float(
            human[-1] @ shadow[-1] / np.linalg.norm(human[-1]) / np.linalg.norm(shadow[-1])
        )
        for k, j in enumerate(idx):
            axes[0, col].plot(s, q[:, j], label=THUMB_JOINTS[k])
        axes[0, col].set_title(f"{motion}: retargeted thumb joints (rad)")
        axes[0, col].legend(fontsize=8)
        for k, (axis, color) in enumerate(zip("xyz", ("tab:red", "tab:green", "tab:blue"), strict=True)):
            axes[1, col].plot(s, 1e3 * human[:, k], color=color, label=f"human {axis}")
            axes[1, col].plot(s, 1e3 * shadow[:, k], color=color, ls="--", label=f"Shadow {axis}")
        axes[1, col].set_title(f"thumb-tip displacement (mm), palm frame; cos = {cosines[motion]:.2f}")
        axes[1, col].set_xlabel(f"{motion} amount")
        axes[1, col].legend(fontsize=7, ncol=2)
    fig.text(0.5, 0.005, "palm frame: x toward the thumb side, y dorsal, z toward the fingers", ha="center")
    fig.tight_layout()
    fig.savefig(out / "thumb_joint_curves.png", dpi=80)
    plt.close(fig)

    renderer = mujoco.Renderer(poser.model, size, size)
    for motion in MOTIONS:
        s, skel, q = motion_angles(motion, steps=3)
        fig = plt.figure(figsize=(14, 8))
        for k in range(3):
            poser.pose(q[k])
            cam = poser.camera(VIEW)
            renderer.update_scene(poser.data, camera=cam)
            ax = fig.add_subplot(2, 3, k + 1, projection="3d")
            _draw_skeleton(ax, skel[k], poser, cam)
            ax.set_title(f"human, {motion} = {s[k]:.1f}")
            ax = fig.add_subplot(2, 3, k + 4)
            ax.imshow(renderer.render())
            ax.set_axis_off()
            angles = " ".join(f"{j[2:]}={q[k, i]:+.2f}" for j, i in zip(THUMB_JOINTS, idx, strict=True))
            ax.set_title(f"Shadow: {angles}", fontsize=7)
        fig.suptitle(f"thumb {motion}: human skeleton (thumb red) -> retargeted Shadow right hand")
        fig.savefig(out / f"thumb_{motion}.png", dpi=80)
        plt.close(fig)
    renderer.close()
    return cosines


def main(argv: list[str] | None = None) -> None:
    """CLI entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("build/thumb_demo"))
    parser.add_argument("--size", type=int, default=360, help="render size (px)")
    args = parser.parse_args(argv)
    cosines = write_demo(args.out, args.size)
    print(f"wrote {args.out}/thumb_*.png; tip-displacement cosine human vs Shadow: "
          + ", ".join(f"{m} {c:.2f}" for m, c in cosines.items()))  # fmt: skip


if __name__ == "__main__":
    main()
