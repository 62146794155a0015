"""Evaluation metrics (task + naturalness) and ``python -m apr_learning.eval.metrics <bag|rollout.npz>``.

Public API: ``cpsi``, ``bse``, ``fac`` over FEATURE_JOINTS angles; ``task_f1``,
``note_f1`` and friends over key rolls; ``score_rollout`` / ``score_bag`` / ``score_path`` give
the flat dict the CLI prints as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from apr_learning.dataset.joint_state_bag import (
    DEFAULT_TOPICS,
    BagReadError,
    NoJointStateError,
    read_joint_state_bag,
)
from apr_learning.eval.naturalness import (
    FAC_LAMBDA,
    NATURALNESS_METRICS,
    bse,
    cpsi,
    fac,
    feature_joint_ranges,
    hand_naturalness,
    hand_to_feature_joints,
    naturalness_from_hand_joints,
    naturalness_scores,
)
from apr_learning.eval.rollout import Rollout, RolloutFormatError, load_rollout
from apr_learning.eval.task_metrics import (
    DEFAULT_ONSET_TOLERANCE_S,
    PRF,
    MetricInputError,
    global_key_f1,
    note_f1,
    onsets_from_roll,
    per_step_prf,
    sustain_precision_recall,
    task_f1,
    task_scores,
)

__all__ = [
    "FAC_LAMBDA",
    "NATURALNESS_METRICS",
    "PRF",
    "BagReadError",
    "MetricInputError",
    "NoJointStateError",
    "RolloutFormatError",
    "bse",
    "cpsi",
    "fac",
    "feature_joint_ranges",
    "global_key_f1",
    "hand_naturalness",
    "hand_to_feature_joints",
    "naturalness_from_hand_joints",
    "naturalness_scores",
    "note_f1",
    "onsets_from_roll",
    "per_step_prf",
    "score_bag",
    "score_path",
    "score_rollout",
    "sustain_precision_recall",
    "task_f1",
    "task_scores",
]


def score_rollout(rollout: Rollout, onset_tolerance: float = DEFAULT_ONSET_TOLERANCE_S) -> dict[str, float]:
    """Naturalness (always) and task metrics (when the rollout has key rolls) of one episode."""
    rollout.validate()
    out = naturalness_from_hand_joints(rollout.hand_joints)
    if rollout.key_activation is not None and rollout.goal_keys is not None:
        out.update(
            task_scores(
                rollout.key_activation,
                rollout.goal_keys,
                rollout.control_dt,
                rollout.sustain_activation,
                rollout.goal_sustain,
                onset_tolerance,
            )
        )
    if rollout.reward_task is not None:
        out["return_task"] = float(rollout.reward_task.sum())
    out["num_steps"] = rollout.num_steps
    return out


def score_bag(
    path: str | Path, topics: dict[str, str] | None = None, repair: bool = False
) -> dict[str, float]:
    """Naturalness of the hands in a bag: JointState topics as recorded (e.g. the hand_retargeter's
    output), or — when the bag has no JointState — HandSkeleton captures retargeted and resampled
    to 20 Hz exactly as the APR reference dataset is built (how natural is the reference itself?).
    An interrupted recording fails with the repair command; ``repair`` reads its repaired copy."""
    from apr_learning.dataset.bag_reader import DatasetError, readable_bag

    try:
        path = readable_bag(path, repair)
    except DatasetError as exc:
        raise BagReadError(str(exc)) from exc
    try:
        q18, times = read_joint_state_bag(path, topics)
        source = "joint_states"
    except NoJointStateError:
        q18, times = _retargeted_skeletons(path)
        source = "retargeted_skeleton"
    out: dict[str, Any] = naturalness_scores(q18)
    for side, t in times.items():
        out[f"{side}_num_samples"] = int(len(t))
        out[f"{side}_duration_s"] = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    out["hand_source"] = source
    return out


def _retargeted_skeletons(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """side → (T, 18) angles of every 20 Hz segment of ``apr_learning.dataset.build.build_dataset``."""
    from apr_learning.dataset.bag_reader import DatasetError
    from apr_learning.dataset.build import build_dataset

    try:
        ds = build_dataset([Path(path)])
    except DatasetError as exc:
        raise BagReadError(
            f"{path}: no JointState topic, and no usable HandSkeleton capture ({exc})"
        ) from exc
    q18: dict[str, np.ndarray] = {}
    times: dict[str, np.ndarray] = {}
    for side in ("left", "right"):
        segs = [s for s in ds.segments if s.side == side]
        if segs:
            q18[side] = hand_to_feature_joints(np.concatenate([s.q24 for s in segs]))
            times[side] = np.concatenate([s.t for s in segs])
    if not q18:
        raise BagReadError(f"{path}: no hand segment survived the dataset builder")
    return q18, times


def score_path(
    path: str | Path, topics: dict[str, str] | None = None, repair: bool = False, **kwargs: Any
) -> dict[str, Any]:
    """Score a rollout ``.npz`` or a rosbag2 (folder, ``.mcap`` or ``.db3``): the CLI's JSON object.
    ``repair``: an interrupted recording is scored from its repaired copy (apr_capture.bag_repair)."""
    path = Path(path)
    if not path.exists():
        raise MetricInputError(f"no such recording: {path}")
    if path.is_file() and path.suffix == ".npz":
        rollout = load_rollout(path)
        return {
            "source": str(path),
            "kind": "rollout",
            "meta": rollout.meta,
            "metrics": score_rollout(rollout, **kwargs),
        }
    return {"source": str(path), "kind": "bag", "metrics": score_bag(path, topics, repair)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m apr_learning.eval.metrics",
        description="Score a rollout (.npz) or a JointState rosbag2: F1 and cPSI/BSE/FAC (lower is better).",
    )
    parser.add_argument("recording", nargs="+", type=Path, help="rollout .npz files and/or rosbag2 folders")
    parser.add_argument("--out", type=Path, help="also write the JSON here")
    parser.add_argument(
        "--left-topic", default=DEFAULT_TOPICS["left"], help="JointState topic of the left hand"
    )
    parser.add_argument(
        "--right-topic", default=DEFAULT_TOPICS["right"], help="JointState topic of the right hand"
    )
    parser.add_argument(
        "--onset-tolerance", type=float, default=DEFAULT_ONSET_TOLERANCE_S, help="note F1 onset window (s)"
    )
    parser.add_argument(
        "--repair",
        action="store_true",
        help="score an interrupted recording from its repaired copy BAG.repaired (made if missing)",
    )
    args = parser.parse_args(argv)
    topics = {"left": args.left_topic, "right": args.right_topic}
    try:
        results = [
            score_path(p, topics, args.repair, onset_tolerance=args.onset_tolerance) for p in args.recording
        ]
    except MetricInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    doc = results[0] if len(results) == 1 else results
    text = json.dumps(doc, indent=2)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
