"""Motion-naturalness metrics of the paper (cPSI, BSE, FAC) over the 18 FEATURE_JOINTS angles."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Final

import numpy as np
from apr_hand.spec import (
    FEATURE_JOINTS,
    HAND_JOINTS,
    LONG_FINGER_JOINTS,
    NUM_FEATURE_JOINTS,
    NUM_HAND_JOINTS,
    SIDES,
    Side,
)

from apr_learning.eval.task_metrics import MetricInputError

FAC_LAMBDA: Final[float] = 0.1  # paper, "Evaluation Metrics": weight of the hyperextension penalty
BSE_RATIO: Final[float] = 2.0 / 3.0  # q_DIP ≈ ⅔ q_PIP (flexor digitorum profundus coupling)
NATURALNESS_METRICS: Final[tuple[str, ...]] = ("cpsi", "bse", "fac")

_FEATURE_INDEX: Final[dict[str, int]] = {n: i for i, n in enumerate(FEATURE_JOINTS)}
# (4, 3) column indices into a FEATURE_JOINTS vector: (MCP, PIP, DIP) = (J3, J2, J1) per long finger.
_MPD: Final[np.ndarray] = np.array(
    [[_FEATURE_INDEX[j] for j in LONG_FINGER_JOINTS[f]] for f in ("index", "middle", "ring", "little")]
)
_HAND_TO_FEATURE: Final[np.ndarray] = np.array([HAND_JOINTS.index(j) for j in FEATURE_JOINTS])


def _as_q18(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (NUM_FEATURE_JOINTS,):
        raise MetricInputError(
            f"q must be (T, {NUM_FEATURE_JOINTS}) FEATURE_JOINTS angles, got shape {q.shape}; "
            "convert (T, 24) HAND_JOINTS angles with hand_to_feature_joints()"
        )
    q = q.reshape(-1, NUM_FEATURE_JOINTS)
    if q.shape[0] == 0:
        raise MetricInputError("empty trajectory (T = 0)")
    if not np.all(np.isfinite(q)):
        raise MetricInputError("joint angles contain NaN or inf")
    return q


def hand_to_feature_joints(q24: np.ndarray) -> np.ndarray:
    """(…, 24) HAND_JOINTS-order angles → (…, 18) FEATURE_JOINTS-order angles."""
    q24 = np.asarray(q24)
    if q24.shape[-1:] != (NUM_HAND_JOINTS,):
        raise MetricInputError(f"expected (..., {NUM_HAND_JOINTS}) HAND_JOINTS angles, got {q24.shape}")
    return q24[..., _HAND_TO_FEATURE]


def cpsi(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Continuous Posture Strain Index, the paper's cPSI equation.

    cPSI = 1/(T·D) Σ_t Σ_i ((2 q_{t,i} − (q_i^max + q_i^min)) / (q_i^max − q_i^min))², D = 18:
    0 at mid-range, 1 at either joint limit. ``q`` (T, 18) rad, ``lo``/``hi`` (18,) joint limits.
    """
    q = _as_q18(q)
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    if lo.shape != (NUM_FEATURE_JOINTS,) or hi.shape != (NUM_FEATURE_JOINTS,):
        raise MetricInputError(f"lo and hi must be ({NUM_FEATURE_JOINTS},), got {lo.shape} and {hi.shape}")
    if np.any(hi <= lo):
        raise MetricInputError(f"every joint range must have hi > lo; got lo={lo}, hi={hi}")
    z = (2.0 * q - (hi + lo)) / (hi - lo)
    return float(np.mean(z**2))


def bse(q: np.ndarray) -> float:
    """Biomechanical Synergy Error, the paper's BSE equation.

    BSE = 1/(T·4) Σ_t Σ_f (q_DIP^(f) − ⅔ q_PIP^(f))² over the four long fingers, with DIP = J1 and
    PIP = J2 (Shadow naming). ``q`` (T, 18) FEATURE_JOINTS angles in rad.
    """
    q = _as_q18(q)
    pip, dip = q[:, _MPD[:, 1]], q[:, _MPD[:, 2]]
    return float(np.mean((dip - BSE_RATIO * pip) ** 2))


def fac(q: np.ndarray, lam: float = FAC_LAMBDA) -> float:
    """Finger Arc Continuity, the paper's FAC equation.

    FAC = 1/(T·4) Σ_t Σ_f [(q_MCP − 2 q_PIP + q_DIP)² + λ Σ_{j∈{M,P,D}} max(−q_j, 0)²], λ = 0.1:
    the discrete Laplacian of the finger's joint profile plus a hyperextension penalty.
    ``q`` (T, 18) FEATURE_JOINTS angles in rad; MCP/PIP/DIP = J3/J2/J1.
    """
    q = _as_q18(q)
    mpd = q[:, _MPD]  # (T, 4, 3)
    laplacian = mpd[..., 0] - 2.0 * mpd[..., 1] + mpd[..., 2]
    hyper = np.sum(np.maximum(-mpd, 0.0) ** 2, axis=-1)
    return float(np.mean(laplacian**2 + lam * hyper))


def feature_joint_ranges(side: Side) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of the 18 FEATURE_JOINTS of one hand, from the compiled MJCF hand model (rad)."""
    from apr_hand.limits import hand_joint_limits  # hands_model()'s jnt_range, compiled once

    lim = hand_joint_limits(side)[_HAND_TO_FEATURE]
    return lim[:, 0], lim[:, 1]


def hand_naturalness(q18: np.ndarray, side: Side) -> dict[str, float]:
    """cPSI, BSE, FAC of one hand's (T, 18) FEATURE_JOINTS trajectory (limits of that side)."""
    lo, hi = feature_joint_ranges(side)
    return {"cpsi": cpsi(q18, lo, hi), "bse": bse(q18), "fac": fac(q18)}


def naturalness_scores(q18_by_side: Mapping[str, np.ndarray]) -> dict[str, float]:
    """The reported scores: each metric averaged over the hands present (the paper: left and right),
    plus per-hand values as ``left_cpsi`` … ``right_fac``. ``q18_by_side``: side → (T, 18) rad."""
    if not q18_by_side:
        raise MetricInputError("no hand trajectory given: need at least one of 'left'/'right'")
    per_side = {}
    for side, q in q18_by_side.items():
        if side not in SIDES:
            raise MetricInputError(f"side must be 'left' or 'right', got {side!r}")
        per_side[side] = hand_naturalness(q, side)  # type: ignore[arg-type]
    out = {m: float(np.mean([s[m] for s in per_side.values()])) for m in NATURALNESS_METRICS}
    for side, scores in per_side.items():
        out.update({f"{side}_{m}": v for m, v in scores.items()})
    return out


def naturalness_from_hand_joints(hand_joints: np.ndarray) -> dict[str, float]:
    """Scores of a rollout's (T, 2, 24) HAND_JOINTS angles (left, right)."""
    hand_joints = np.asarray(hand_joints)
    if hand_joints.ndim != 3 or hand_joints.shape[1:] != (2, NUM_HAND_JOINTS):
        raise MetricInputError(f"hand_joints must be (T, 2, {NUM_HAND_JOINTS}), got {hand_joints.shape}")
    q18 = hand_to_feature_joints(hand_joints)
    return naturalness_scores({"left": q18[:, 0], "right": q18[:, 1]})
