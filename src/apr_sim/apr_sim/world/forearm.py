"""Where the forearms may slide, and how stiffly: PianoMime's slides (default) or wider ones.

PianoMime's forearm (``robopianist/models/hands/shadow_hand.py`` ``_FOREARM_DOFS``; the keyboard
slide's range is set by ``robopianist/suite/tasks/base.py`` ``_add_hand``) has three slides on the
``rh_forearm`` body, whose quaternion the task replaces by (−1, −1, 1, 1)/2 (our ``HAND_MOUNT_QUAT``).
Turned into the world (our mount's slides run along the world axes):

=================  ==========  ========================  ====================================  =========
PianoMime slide    local axis  world axis (= our slide)  range (m, from the mount)             stiffness
=================  ==========  ========================  ====================================  =========
``forearm_tx``     −x          +y (``ty``, keyboard)     −H − y_mount … H − y_mount             300 N/m
``forearm_ty``     +z          −x (``tx``, depth)        −0.1 … 0.1                             300 N/m
``forearm_tz``     +y          +z (``tz``, height)       −0.04 … 0 (only down from the mount)   1000 N/m
=================  ==========  ========================  ====================================  =========

H is the piano base's half length along the keyboard (RoboPianist's ``piano.size[1]``), so either
hand's mount can reach every key. The slide servos are kp = 3 × stiffness (``env_model``).

``FOREARM_SLIDES``:

* ``"pianomime"`` (default): the table above. A fidelity fix: until issue 19 this project read
  PianoMime's axes wrong (its 1000 N/m on depth, its 4 cm on no slide at all).
* ``"wide"``: this project's slides before that, kept as an option: ``apr_hand.model``'s
  ``FOREARM_RANGE`` (depth −0.2 … 0.1, ±0.65 along the keyboard, height ±0.1) and 1000 N/m on depth,
  300 along the keyboard and vertically. Its measured effect on the prior is in ``docs/world.md``.
  The live mirror (``apr_sim.serve.hand_mirror``) drives these by default: a player's wrist moves
  more than PianoMime's 4 cm of height, which was sized for an IK prior plus a small residual.

The IK prior's box limits are the same ranges (``ik_hands_model``), as in PianoMime, whose QP reads
them off the simulated model.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Final

import mujoco
from apr_hand.model import FOREARM_RANGE, HAND_MOUNT_POS, build_hands_spec
from apr_hand.spec import FOREARM_ACTUATORS, FOREARM_JOINTS, PREFIX, SIDES, Side

from apr_sim.world.piano_geometry import PIANO_LENGTH

FOREARM_SLIDES: Final[tuple[str, ...]] = ("pianomime", "wide")
DEFAULT_FOREARM_SLIDES: Final[str] = "pianomime"
PIANOMIME_DEPTH_RANGE: Final[tuple[float, float]] = (-0.1, 0.1)
PIANOMIME_HEIGHT_RANGE: Final[tuple[float, float]] = (-0.04, 0.0)
# Stiffness (N/m) per slide in our axes (tx depth, ty keyboard, tz height).
SLIDE_STIFFNESS: Final[dict[str, tuple[float, float, float]]] = {
    "pianomime": (300.0, 300.0, 1000.0),
    "wide": (1000.0, 300.0, 300.0),
}


class ForearmSlidesError(ValueError):
    """An unknown ``forearm_slides`` name."""


def check_forearm_slides(slides: str) -> str:
    """``slides`` if it is one of ``FOREARM_SLIDES``; ForearmSlidesError naming them otherwise."""
    if slides not in FOREARM_SLIDES:
        raise ForearmSlidesError(f"forearm_slides {slides!r} unknown: use one of {', '.join(FOREARM_SLIDES)}")
    return slides


def slide_ranges(side: Side, slides: str = DEFAULT_FOREARM_SLIDES) -> dict[str, tuple[float, float]]:
    """Range (m, relative to the mount) of each of ``side``'s forearm slides (FOREARM_JOINTS order)."""
    if check_forearm_slides(slides) == "wide":
        return dict(FOREARM_RANGE)
    half, y = PIANO_LENGTH / 2, HAND_MOUNT_POS[side][1]
    return {
        "forearm_tx": PIANOMIME_DEPTH_RANGE,
        "forearm_ty": (-half - y, half - y),
        "forearm_tz": PIANOMIME_HEIGHT_RANGE,
    }


def slide_stiffness(slides: str = DEFAULT_FOREARM_SLIDES) -> tuple[float, float, float]:
    """Stiffness (N/m) of the tx, ty, tz slides (the servos' kp is a multiple of it)."""
    return SLIDE_STIFFNESS[check_forearm_slides(slides)]


def set_slide_ranges(spec: mujoco.MjSpec, slides: str = DEFAULT_FOREARM_SLIDES) -> None:
    """Joint range and actuator ctrl range of every forearm slide in ``spec`` (both hands)."""
    for side in SIDES:
        ranges = slide_ranges(side, slides)
        for joint, act in zip(FOREARM_JOINTS, FOREARM_ACTUATORS, strict=True):
            spec.joint(PREFIX[side] + joint).range = list(ranges[joint])
            spec.actuator(PREFIX[side] + act).ctrlrange = list(ranges[joint])


@lru_cache(maxsize=2)
def ik_hands_model(slides: str = DEFAULT_FOREARM_SLIDES) -> mujoco.MjModel:
    """The hands-only model the IK prior solves on, with the world's slide ranges as its limits
    (cached; treat as read-only)."""
    spec = build_hands_spec()
    set_slide_ranges(spec, slides)
    return spec.compile()
