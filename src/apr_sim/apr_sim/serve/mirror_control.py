"""The live mirror's hand control: retargeted joint angles → actuator targets, and when to hold a hand.

* ``joint_vector``: a ``sensor_msgs/JointState`` of the retargeter (Shadow names, any order) → the 24
  ``HAND_JOINTS`` angles; a missing joint or a non-finite angle rejects the frame.
* ``hand_controls``: 24 angles → the 20 ``HAND_ACTUATORS`` targets; a tendon actuator ``A_{F}J0`` gets
  q_{F}J1 + q_{F}J2 (``TENDON_ACTUATOR_JOINTS``), every other ``A_X`` gets q_X.
* ``HandGate``: per hand, whether the mirror may follow it now (calibrated, skeleton tracked with a
  valid wrist, both streams fresh) or must hold it where it is, with the reason in words.

Pure numpy (the actuator matrix read once off the compiled model); names and orders come from
``apr_hand.spec``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from apr_hand.model import hands_model
from apr_hand.spec import HAND_ACTUATORS, HAND_JOINTS, Side, prefixed

from apr_sim.world.ik import joint_to_actuator_matrix


@lru_cache(maxsize=1)
def actuator_matrix() -> np.ndarray:
    """(20, 24) M with controls = M @ q, in ``HAND_ACTUATORS`` × ``HAND_JOINTS`` order: the compiled
    Shadow model's own transmissions (``world.ik.joint_to_actuator_matrix``, which the IK prior uses
    too): gear · q for a joint actuator, q_J1 + q_J2 for a J0 tendon."""
    model = hands_model(("right",))  # both hands' MJCFs have the same transmissions
    full = joint_to_actuator_matrix(model)
    rows = [model.actuator(n).id for n in prefixed("right", HAND_ACTUATORS)]
    cols = [model.jnt_qposadr[model.joint(n).id] for n in prefixed("right", HAND_JOINTS)]
    out = full[np.ix_(rows, cols)]
    out.setflags(write=False)
    return out


class MirrorInputError(ValueError):
    """A hand frame the mirror cannot use (the message says why)."""


def joint_vector(side: Side, names: list[str], positions: list[float]) -> np.ndarray:
    """(24,) angles in ``HAND_JOINTS`` order from a JointState's names/positions (``lh_``/``rh_`` names)."""
    if len(names) != len(positions):
        raise MirrorInputError(f"{len(names)} joint names but {len(positions)} positions")
    by_name = dict(zip(names, positions, strict=True))
    wanted = prefixed(side, HAND_JOINTS)
    missing = [n for n in wanted if n not in by_name]
    if missing:
        raise MirrorInputError(f"{side} joint state lacks {missing[:3]}{'…' if len(missing) > 3 else ''}")
    q = np.array([by_name[n] for n in wanted], dtype=float)
    if not np.all(np.isfinite(q)):
        raise MirrorInputError(f"{side} joint state has non-finite angles")
    return q


def hand_controls(q: np.ndarray) -> np.ndarray:
    """(20,) actuator targets in ``HAND_ACTUATORS`` order for 24 joint angles (tendons: J1 + J2)."""
    q = np.asarray(q, dtype=float)
    if q.shape[-1] != len(HAND_JOINTS):
        raise MirrorInputError(f"expected {len(HAND_JOINTS)} joint angles, got shape {q.shape}")
    return q @ actuator_matrix().T


@dataclass
class HandGate:
    """Whether one hand is followed or held, from the times its inputs last arrived.

    Attributes:
        stale_s: an input older than this (s) counts as lost.
        joints_at / skeleton_at: monotonic arrival time of the last usable joint state / tracked
            skeleton (None: none yet).
        tracked: whether the last skeleton was tracked with a valid wrist.
    """

    stale_s: float
    joints_at: float | None = None
    skeleton_at: float | None = None
    tracked: bool = False
    _following: bool = field(default=False, init=False)

    def on_joints(self, now: float) -> None:
        """A usable joint state arrived."""
        self.joints_at = now

    def on_skeleton(self, now: float, tracked: bool) -> None:
        """A skeleton arrived (tracked: tracked and its wrist valid)."""
        self.tracked = tracked
        if tracked:
            self.skeleton_at = now

    def problem(self, now: float, calibrated: bool) -> str | None:
        """Why the hand must be held now, or None when it can be followed."""
        if self.skeleton_at is None:
            return "no tracked skeleton yet"
        if not self.tracked:
            return "tracking lost (skeleton not tracked)"
        if now - self.skeleton_at > self.stale_s:
            return f"skeleton stale ({now - self.skeleton_at:.2f} s old)"
        if self.joints_at is None:
            return "no retargeted joint state yet"
        if now - self.joints_at > self.stale_s:
            return f"joint states stale ({now - self.joints_at:.2f} s old: invalid frames or no retargeter)"
        if not calibrated:
            return "not calibrated yet"
        return None

    def update(self, now: float, calibrated: bool) -> tuple[bool, str | None]:
        """(follow now?, a transition to report or None): "lost: <why>" / "following"."""
        why = self.problem(now, calibrated)
        follow = why is None
        change = None
        if follow != self._following:
            change = "following" if follow else f"lost: {why}"
        self._following = follow
        return follow, change
