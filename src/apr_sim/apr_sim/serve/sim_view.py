"""The live mirror's sim as the headset page draws it (issue 31): ``apr_hand.view_model``'s view of
both hands and the keyboard, sent once on ``mirror/view``; per frame the mirror's
``sim/hands/{side}/joint_states`` (27 arm joints each) and ``piano/keys`` (88 key angles) place every
collision geom.

``placement`` maps the sim's world into the tracking frame (REP-103) from the mirror's calibration:
the inverse of ``mirror_calibration``'s mapping, through the midpoint of both hands, so the keyboard
lies where the player rested their hands (each drawn hand then sits a constant offset from the
player's own: the sim's hand spacing is not the player's).
"""

from __future__ import annotations

import json
from functools import lru_cache

import mujoco
import numpy as np
from apr_hand.spec import SIDES
from apr_hand.view_model import VIEW_VERSION, body_poses, forward_kinematics, view_model

from apr_sim.serve.mirror_calibration import BODY_TO_KEYBOARD, Calibration, rot_z

__all__ = ["VIEW_VERSION", "body_poses", "forward_kinematics", "placement", "view_message", "view_model"]


def placement(calibration: Calibration, sim_wrists: dict[str, np.ndarray], scale: float) -> np.ndarray:
    """4×4 similarity that maps a point of the sim's world to the tracking frame (REP-103):
    p = p_mid + Rz(θ)·K·(x − x_mid) / scale, the inverse of ``mirror_calibration``'s mapping, with
    p_mid the mean resting wrist at calibration and x_mid the mean sim wrist at the rest pose."""
    if scale <= 0:
        raise ValueError(f"scale must be > 0, got {scale}")
    p_mid = np.mean([calibration.wrist[s] for s in SIDES], axis=0)
    x_mid = np.mean([np.asarray(sim_wrists[s], float) for s in SIDES], axis=0)
    linear = rot_z(calibration.heading) @ BODY_TO_KEYBOARD.T / scale
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = linear, p_mid - linear @ x_mid
    return out


@lru_cache(maxsize=4)
def _view_json(model: mujoco.MjModel) -> str:
    return json.dumps(view_model(model), separators=(",", ":"))


def view_message(
    model: mujoco.MjModel, calibration: Calibration | None, rest_wrists: dict[str, np.ndarray], scale: float
) -> str:
    """``mirror/view``'s JSON: ``{"type": "sim_view", "model": view_model, "placement": 4×4 rows or
    null before a calibration, "scale"}`` (the model's part built once per model)."""
    place = None if calibration is None else placement(calibration, rest_wrists, scale).tolist()
    head = json.dumps({"type": "sim_view", "version": VIEW_VERSION, "placement": place, "scale": scale})
    return head[:-1] + ',"model":' + _view_json(model) + "}"
