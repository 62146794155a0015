"""Task metrics: per-step key F1 (RoboPianist's), global-count key F1, note-onset F1, sustain P/R."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Final

import numpy as np
from apr_hand.constants import NUM_KEYS

DEFAULT_ONSET_TOLERANCE_S: Final[float] = 0.1  # ±2 control steps at 20 Hz


class MetricInputError(ValueError):
    """An array handed to a metric has the wrong shape, length or contents."""


@dataclass(frozen=True)
class PRF:
    """Precision, recall and F1 (each in [0, 1])."""

    precision: float
    recall: float
    f1: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def _as_rolls(activations: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(activations).astype(bool)
    true = np.asarray(goals).astype(bool)
    if pred.ndim == 1 and true.ndim == 1:  # a single step
        pred, true = pred[None], true[None]
    if pred.shape != true.shape or pred.ndim != 2:
        raise MetricInputError(
            f"activations {pred.shape} and goals {true.shape} must both be (T, K) with the same shape"
        )
    if pred.shape[0] == 0:
        raise MetricInputError("empty roll (T = 0): record at least one control step")
    return pred, true


def _safe_ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """num / den, and 1 where den == 0 (zero_division = 1)."""
    num = np.asarray(num, dtype=np.float64)
    den = np.asarray(den, dtype=np.float64)
    return np.where(den > 0, num / np.maximum(den, 1.0), 1.0)


def step_key_f1(active, goal):
    """Per-step key F1 = 2·TP / (2·TP + FP + FN) over the last axis, and 1 where there is nothing to
    press and nothing pressed (``zero_division = 1``, RoboPianist's convention): (…, K) bool each →
    (…). The one definition for numpy rolls (``per_step_prf``) and torch batches on a device (the
    rollout collector, ``rl.collect``): operators and ``.clip`` only, no branch or host sync."""
    tp = (active & goal).sum(-1)
    denom = 2 * tp + (active & ~goal).sum(-1) + (~active & goal).sum(-1)
    return 2 * tp / denom.clip(min=1) + (denom == 0)  # + 1 exactly where denom is 0 (then tp = 0)


def per_step_prf(activations: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per control step precision, recall, F1 of key activations vs goals, each (T,).

    Binary scores over the K keys of each step with ``zero_division = 1``: a step with no pressed key
    has precision 1, a step with no goal key has recall 1, and a silent step that should be silent has
    F1 = 1. F1 = 2·TP / (2·TP + FP + FN) (= the harmonic mean of P and R whenever it is defined).
    """
    pred, true = _as_rolls(activations, goals)
    tp = np.sum(pred & true, axis=1)
    fp = np.sum(pred & ~true, axis=1)
    fn = np.sum(~pred & true, axis=1)
    return _safe_ratio(tp, tp + fp), _safe_ratio(tp, tp + fn), step_key_f1(pred, true)


def task_f1(activations: np.ndarray, goals: np.ndarray) -> PRF:
    """The paper's F1 (Eq. F1 = 2·P·R / (P + R)) as RoboPianist evaluates it.

    Precision, recall and F1 are computed per control step over the 88 key activations
    (``zero_division = 1``, see :func:`per_step_prf`) and each is averaged over the T steps.
    ``activations``/``goals``: (T, 88) bool.
    """
    p, r, f = per_step_prf(activations, goals)
    return PRF(float(p.mean()), float(r.mean()), float(f.mean()))


def global_key_f1(activations: np.ndarray, goals: np.ndarray) -> PRF:
    """Key-activation P/R/F1 from counts pooled over all steps and keys (not RoboPianist's average)."""
    pred, true = _as_rolls(activations, goals)
    tp, fp, fn = np.sum(pred & true), np.sum(pred & ~true), np.sum(~pred & true)
    return PRF(
        float(_safe_ratio(tp, tp + fp)),
        float(_safe_ratio(tp, tp + fn)),
        float(_safe_ratio(2 * tp, 2 * tp + fp + fn)),
    )


def onsets_from_roll(roll: np.ndarray, control_dt: float) -> list[tuple[int, float]]:
    """(key, onset time s) of every rising edge of a (T, K) bool roll (a key active at step 0 starts at 0)."""
    roll = np.asarray(roll).astype(bool)
    if roll.ndim != 2:
        raise MetricInputError(f"roll must be (T, K), got shape {roll.shape}")
    prev = np.vstack([np.zeros((1, roll.shape[1]), dtype=bool), roll[:-1]])
    steps, keys = np.nonzero(roll & ~prev)
    return [(int(k), float(s) * control_dt) for s, k in zip(steps, keys, strict=True)]


def _match_count(pred_times: list[float], true_times: list[float], tolerance: float) -> int:
    """Largest one-to-one matching of onsets on one key with |t_pred − t_true| ≤ tolerance.

    Two-pointer greedy over sorted times; optimal for this interval-tolerance matching (exchange
    argument: the earliest onset overall either matches the earliest one of the other list or nothing).
    """
    a, b = sorted(pred_times), sorted(true_times)
    i = j = matched = 0
    eps = 1e-9  # times are multiples of control_dt: keep a boundary onset at exactly ±tolerance
    while i < len(a) and j < len(b):
        if abs(a[i] - b[j]) <= tolerance + eps:
            matched, i, j = matched + 1, i + 1, j + 1
        elif a[i] < b[j]:
            i += 1
        else:
            j += 1
    return matched


def note_f1(
    pred_onsets: list[tuple[int, float]],
    goal_onsets: list[tuple[int, float]],
    tolerance: float = DEFAULT_ONSET_TOLERANCE_S,
) -> PRF:
    """Note-level (onset) P/R/F1: a played onset counts if it matches a goal onset of the same key
    within ``tolerance`` seconds, one to one. ``zero_division = 1`` (no notes at all scores 1).

    Onsets are ``(key, time_s)`` pairs, e.g. from :func:`onsets_from_roll` or a song's notes.
    """
    if tolerance < 0:
        raise MetricInputError(f"onset tolerance must be >= 0 s, got {tolerance}")
    by_key_pred: dict[int, list[float]] = {}
    by_key_true: dict[int, list[float]] = {}
    for k, t in pred_onsets:
        by_key_pred.setdefault(int(k), []).append(float(t))
    for k, t in goal_onsets:
        by_key_true.setdefault(int(k), []).append(float(t))
    tp = sum(_match_count(by_key_pred.get(k, []), ts, tolerance) for k, ts in by_key_true.items())
    n_pred, n_true = len(pred_onsets), len(goal_onsets)
    return PRF(
        float(_safe_ratio(tp, n_pred)),
        float(_safe_ratio(tp, n_true)),
        float(_safe_ratio(2 * tp, n_pred + n_true)),
    )


def sustain_precision_recall(sustain: np.ndarray, goal_sustain: np.ndarray) -> PRF:
    """Sustain pedal P/R/F1 over control steps (counts pooled over the episode, zero_division = 1)."""
    s = np.asarray(sustain).astype(bool).reshape(-1, 1)
    g = np.asarray(goal_sustain).astype(bool).reshape(-1, 1)
    return global_key_f1(s, g)


def task_scores(
    key_activation: np.ndarray,
    goal_keys: np.ndarray,
    control_dt: float,
    sustain_activation: np.ndarray | None = None,
    goal_sustain: np.ndarray | None = None,
    onset_tolerance: float = DEFAULT_ONSET_TOLERANCE_S,
) -> dict[str, float]:
    """All task metrics of one episode as a flat dict (the JSON/CSV columns)."""
    key_activation = np.asarray(key_activation)
    goal_keys = np.asarray(goal_keys)
    if key_activation.ndim != 2 or key_activation.shape[1] != NUM_KEYS:
        raise MetricInputError(f"key_activation must be (T, {NUM_KEYS}), got {key_activation.shape}")
    out: dict[str, float] = {}
    for prefix, prf in (
        ("", task_f1(key_activation, goal_keys)),
        ("global_", global_key_f1(key_activation, goal_keys)),
        (
            "note_",
            note_f1(
                onsets_from_roll(key_activation, control_dt),
                onsets_from_roll(goal_keys, control_dt),
                onset_tolerance,
            ),
        ),
    ):
        out.update({prefix + k: v for k, v in prf.as_dict().items()})
    if sustain_activation is not None and goal_sustain is not None:
        sus = sustain_precision_recall(sustain_activation, goal_sustain)
        out.update({"sustain_precision": sus.precision, "sustain_recall": sus.recall, "sustain_f1": sus.f1})
    return out
