"""The rollout file (.npz): one recorded episode of PianoEnv, as the metrics and videos read it.

Format ``apr_rollout/1`` (``numpy.savez_compressed``; T = control steps recorded, one row per
``env.step``, taken from that step's ``info``):

======================  ==============  ======================================================
key                     shape / dtype   meaning
======================  ==============  ======================================================
``format``              str             ``"apr_rollout/1"``
``hand_joints``         (T, 2, 24) f32  ``info["hand_joints"]``: left, right; HAND_JOINTS order, rad
``key_activation``      (T, 88) bool    ``info["key_activation"]`` (optional, with goal_keys)
``goal_keys``           (T, 88) bool    ``info["goal_keys"]``
``sustain_activation``  (T,) bool       ``info["sustain_activation"]`` (optional, with goal_sustain)
``goal_sustain``        (T,) bool       ``info["goal_sustain"]``
``reward_task``         (T,) f32        r^G of each step (optional)
``qpos``                (T, nq) f64     full scene qpos after each step, for re-rendering (optional)
``control_dt``          () f64          seconds per step (0.05 at 20 Hz)
``meta``                str             JSON: song, method, checkpoint, seed, … (free form)
======================  ==============  ======================================================
"""

from __future__ import annotations

import json
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
from apr_hand.constants import CONTROL_DT
from apr_sim.env.step_info import STEP_SHAPE

from apr_learning.eval.task_metrics import MetricInputError

ROLLOUT_FORMAT: Final[str] = "apr_rollout/1"


class RolloutFormatError(MetricInputError):
    """A rollout file is missing a key or holds arrays of the wrong shape."""


@dataclass
class Rollout:
    """One episode's per-step arrays (see the module docstring for shapes)."""

    hand_joints: np.ndarray
    key_activation: np.ndarray | None = None
    goal_keys: np.ndarray | None = None
    sustain_activation: np.ndarray | None = None
    goal_sustain: np.ndarray | None = None
    reward_task: np.ndarray | None = None
    qpos: np.ndarray | None = None
    control_dt: float = CONTROL_DT
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def num_steps(self) -> int:
        return int(self.hand_joints.shape[0])

    def validate(self) -> Rollout:
        """Check shapes; raise RolloutFormatError naming the bad key."""
        joints = STEP_SHAPE["hand_joints"]
        t = self.hand_joints.shape[0] if self.hand_joints.ndim == 1 + len(joints) else -1
        if self.hand_joints.shape[1:] != joints or t == 0:
            raise RolloutFormatError(
                f"hand_joints must be (T>0, {', '.join(map(str, joints))}), got {self.hand_joints.shape}"
            )
        per_step = ("key_activation", "goal_keys", "sustain_activation", "goal_sustain")
        expect = {key: (t, *STEP_SHAPE[key]) for key in per_step} | {"reward_task": (t,)}
        for key, shape in expect.items():
            arr = getattr(self, key)
            if arr is not None and arr.shape != shape:
                raise RolloutFormatError(
                    f"{key} must have shape {shape} (T from hand_joints), got {arr.shape}"
                )
        for a, b in (("key_activation", "goal_keys"), ("sustain_activation", "goal_sustain")):
            if (getattr(self, a) is None) != (getattr(self, b) is None):
                raise RolloutFormatError(f"{a} and {b} must be given together")
        if self.qpos is not None and (self.qpos.ndim != 2 or self.qpos.shape[0] != t):
            raise RolloutFormatError(f"qpos must be (T={t}, nq), got {self.qpos.shape}")
        if not self.control_dt > 0:
            raise RolloutFormatError(f"control_dt must be > 0 s, got {self.control_dt}")
        return self

    @staticmethod
    def from_infos(infos: list[dict[str, Any]], control_dt: float = CONTROL_DT, **meta: Any) -> Rollout:
        """Stack the ``info`` dicts of consecutive ``PianoEnv.step`` calls (``apr_sim.env.step_info``)."""
        if not infos:
            raise RolloutFormatError("no steps recorded")

        def stack(key: str, dtype: Any) -> np.ndarray | None:
            if key not in infos[0]:
                return None
            return np.asarray([np.asarray(i[key]) for i in infos], dtype=dtype)

        return Rollout(
            hand_joints=stack("hand_joints", np.float32),
            key_activation=stack("key_activation", bool),
            goal_keys=stack("goal_keys", bool),
            sustain_activation=_squeeze1(stack("sustain_activation", bool)),
            goal_sustain=_squeeze1(stack("goal_sustain", bool)),
            control_dt=control_dt,
            meta=dict(meta),
        ).validate()


def _squeeze1(a: np.ndarray | None) -> np.ndarray | None:
    return None if a is None else a.reshape(a.shape[0])


def save_rollout(path: str | Path, rollout: Rollout) -> Path:
    """Write ``rollout`` as an ``apr_rollout/1`` .npz (the suffix is added if missing)."""
    rollout.validate()
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, Any] = {
        "format": np.array(ROLLOUT_FORMAT),
        "control_dt": np.array(float(rollout.control_dt)),
        "meta": np.array(json.dumps(rollout.meta)),
        "hand_joints": rollout.hand_joints.astype(np.float32),
    }
    for key in ("key_activation", "goal_keys", "sustain_activation", "goal_sustain", "reward_task", "qpos"):
        arr = getattr(rollout, key)
        if arr is not None:
            arrays[key] = arr
    np.savez_compressed(path, **arrays)
    return path


def load_rollout(path: str | Path) -> Rollout:
    """Read an ``apr_rollout/1`` .npz written by :func:`save_rollout`; a damaged or foreign file
    (torn zip, bad deflate stream, object arrays, bad JSON) is a RolloutFormatError, never unpickled."""
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise RolloutFormatError(f"{path}: not a readable .npz rollout ({exc})") from exc
    try:
        with data:
            return _rollout_from(path, data)
    except RolloutFormatError:
        raise
    except (KeyError, ValueError, TypeError, OSError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise RolloutFormatError(f"{path}: damaged .npz rollout ({type(exc).__name__}: {exc})") from exc


def _rollout_from(path: Path, data: Any) -> Rollout:
    fmt = str(data["format"]) if "format" in data else None
    if fmt != ROLLOUT_FORMAT:
        raise RolloutFormatError(f"{path}: format is {fmt!r}, expected {ROLLOUT_FORMAT!r}")
    if "hand_joints" not in data:
        raise RolloutFormatError(f"{path}: missing 'hand_joints' (T, 2, 24)")

    def get(key: str, dtype: Any = None) -> np.ndarray | None:
        return None if key not in data else np.asarray(data[key], dtype=dtype)

    meta = json.loads(str(data["meta"])) if "meta" in data else {}
    if not isinstance(meta, dict):
        raise RolloutFormatError(f"{path}: meta is a {type(meta).__name__}, not a JSON object")
    return Rollout(
        hand_joints=np.asarray(data["hand_joints"], dtype=np.float64),
        key_activation=get("key_activation", bool),
        goal_keys=get("goal_keys", bool),
        sustain_activation=get("sustain_activation", bool),
        goal_sustain=get("goal_sustain", bool),
        reward_task=get("reward_task", np.float64),
        qpos=get("qpos", np.float64),
        control_dt=float(data["control_dt"]) if "control_dt" in data else CONTROL_DT,
        meta=meta,
    ).validate()
