"""The schema of a step's ``info``: one table of fields, from which the vectorised envs are built.

``PianoEnv.step`` returns ``info`` as a (partly nested) dict; ``VecPianoEnv`` (shared memory) and
``RayVecPianoEnv`` (Ray actors) keep one array per field with the env index in front, fill it from
each env's ``info`` (:func:`write_info`) and hand the batch back in the same nesting
(:func:`batched_info`). Adding a field to ``PianoEnv``'s info means adding one row here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from apr_hand.spec import FEATURE_DIM, NUM_HAND_ACTUATORS, NUM_HAND_JOINTS

from apr_sim.world.piano_geometry import NUM_KEYS


@dataclass(frozen=True)
class InfoField:
    """One per-env entry of a step's info: ``path`` into the info dict, per-env shape and dtype."""

    path: tuple[str, ...]
    shape: tuple[int, ...]
    dtype: str
    optional: bool = False  # absent (None) when the env does not compute it (no APR features)

    @property
    def name(self) -> str:
        """The flat name of its batched array, e.g. ``reward_terms.key`` -> ``reward_key``."""
        return "reward_" + self.path[1] if self.path[0] == "reward_terms" else self.path[-1]


STEP_INFO: Final[tuple[InfoField, ...]] = (
    InfoField(("t",), (), "int64"),
    InfoField(("reward_terms", "key"), (), "float64"),
    InfoField(("reward_terms", "sustain"), (), "float64"),
    InfoField(("reward_terms", "forearm"), (), "float64"),
    InfoField(("key_activation",), (NUM_KEYS,), "bool"),
    InfoField(("goal_keys",), (NUM_KEYS,), "bool"),
    InfoField(("sustain_activation",), (), "bool"),
    InfoField(("goal_sustain",), (), "bool"),
    InfoField(("apr_features",), (2, FEATURE_DIM), "float32", optional=True),
    InfoField(("hand_joints",), (2, NUM_HAND_JOINTS), "float64"),
    InfoField(("fingertips",), (2, 5, 3), "float64"),
    InfoField(("demo_fingertips",), (2, 5, 3), "float64"),
    InfoField(("ik_action",), (NUM_HAND_ACTUATORS,), "float64"),
)
"""Every field of ``PianoEnv.step``'s info that the vectorised envs batch."""
STEP_SHAPE: Final[dict[str, tuple[int, ...]]] = {f.name: f.shape for f in STEP_INFO}
"""Per-env shape of each field by its flat name (rollout storage and rollout files are built from it)."""


def _get(info: dict[str, Any], path: tuple[str, ...]) -> Any:
    for key in path:
        info = info[key]
    return info


def write_info(arrays: dict[str, np.ndarray], row: int, info: dict[str, Any]) -> None:
    """Copy one env's step ``info`` into row ``row`` of the batched ``arrays`` (by field name)."""
    for f in STEP_INFO:
        value = _get(info, f.path) if f.path[0] in info or not f.optional else None
        if value is None and f.optional:
            continue
        arrays[f.name][row] = value


def batched_info(arrays: dict[str, np.ndarray], rows: slice = slice(None)) -> dict[str, Any]:
    """Copies of ``rows`` of every field, nested as ``PianoEnv.step``'s info is."""
    out: dict[str, Any] = {}
    for f in STEP_INFO:
        node = out
        for key in f.path[:-1]:
            node = node.setdefault(key, {})
        node[f.path[-1]] = arrays[f.name][rows].copy()
    return out
