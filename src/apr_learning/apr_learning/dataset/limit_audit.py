"""Which retargeted joints pile frames onto a limit: a clamp there turns a spread of human postures into
one robot posture, which a discriminator then reads as the reference's signature.

    python -m apr_learning.dataset.limit_audit BAG [BAG ...] [--thumb-split overflow least_strain]
           [--near 0.05] [--out audit.md]

Retargets every hand's skeleton stream of the bags (unclamped, then as the dataset builder does) and,
per joint and thumb split, reports the fraction of valid frames
  * **at** a limit: the unclamped angle is at or past it, so the clamp (or, for THJ3, the thumb
    split) puts the frame exactly there;
  * **near** a limit: within ``--near`` (5 %) of the joint's range from it after the clamp.
Joints the retargeter never drives (the J4 abductions and LFJ5, held at 0) are left out.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
from apr_hand.limits import clamp_to_limits, hand_joint_limits, limit_sides
from apr_hand.spec import HAND_JOINTS, Side
from apr_retarget.retarget import DRIVEN_SLOTS, retarget
from apr_retarget.thumb import THUMB_SPLITS

from apr_learning.dataset.bag_reader import read_hand_streams

NEAR_FRACTION: Final[float] = 0.05
# The joints the retargeter sets (the J4 abductions and LFJ5 stay 0): its own slots.
DRIVEN: Final[frozenset[int]] = frozenset(DRIVEN_SLOTS.tolist())


@dataclass(frozen=True)
class JointOccupancy:
    """One joint of one side under one thumb split: how its frames sit relative to its limits."""

    side: str
    joint: str
    split: str
    frames: int
    at_lower: float
    at_upper: float
    near: float

    @property
    def at_limit(self) -> float:
        return self.at_lower + self.at_upper


def limit_occupancy(
    unclamped: np.ndarray, side: Side, split: str, near: float = NEAR_FRACTION
) -> list[JointOccupancy]:
    """Per driven joint: fractions of the (T, 24) unclamped angles at/past each limit, and within
    ``near`` of the range from one after clamping."""
    limits = hand_joint_limits(side)
    lo, hi = limits[:, 0], limits[:, 1]
    clamped = clamp_to_limits(unclamped, side)
    span = hi - lo
    at = limit_sides(unclamped, side)  # the same test as the headset page's limit tint
    at_lo, at_hi = at == -1, at == 1
    close = (clamped - lo <= near * span) | (hi - clamped <= near * span)
    n = max(len(unclamped), 1)
    return [
        JointOccupancy(side, j, split, len(unclamped), at_lo[:, k].sum() / n, at_hi[:, k].sum() / n,
                       close[:, k].sum() / n)
        for k, j in enumerate(HAND_JOINTS)
        if k in DRIVEN
    ]  # fmt: skip


def audit_bags(
    bags: Sequence[Path | str], splits: Sequence[str] = THUMB_SPLITS, near: float = NEAR_FRACTION
) -> list[JointOccupancy]:
    """``limit_occupancy`` of every skeleton stream in ``bags`` (valid, finite frames), per split."""
    by_side: dict[str, list[np.ndarray]] = {}
    for bag in bags:
        for stream in read_hand_streams(bag):
            if stream.positions is None:
                continue  # a joint_states topic: already retargeted, nothing to audit
            pos = stream.positions[stream.valid]
            pos = pos[np.isfinite(pos.reshape(len(pos), -1)).all(axis=1)]
            by_side.setdefault(stream.side, []).append(pos)
    if not by_side:
        raise ValueError(f"no skeleton topic with valid frames in {[str(b) for b in bags]}")
    out: list[JointOccupancy] = []
    for split in splits:
        for side, parts in sorted(by_side.items()):
            q = np.concatenate([retarget(p, side, clamp=False, thumb_split=split) for p in parts if len(p)])
            out += limit_occupancy(q, side, split, near)
    return out


def markdown(rows: list[JointOccupancy], near: float = NEAR_FRACTION, threshold: float = 0.05) -> str:
    """One row per joint and side: at-limit and near-limit percentages under each split; joints
    with more than ``threshold`` of their frames at a limit under some split are bold."""
    splits = list(dict.fromkeys(r.split for r in rows))
    cell = {(r.side, r.joint, r.split): r for r in rows}
    keys = list(dict.fromkeys((r.side, r.joint) for r in rows))
    head = "| side | joint | " + " | ".join(f"{s}: at lo / hi | {s}: near" for s in splits) + " |"
    lines = [
        f"Frames at a joint limit (the clamp or the thumb split put them there) and within {near:.0%} "
        "of the range from one.",
        "",
        head,
        "|---|---|" + "---:|---:|" * len(splits),
    ]
    for side, joint in keys:
        cs = [cell[(side, joint, s)] for s in splits]
        name = f"**{joint}**" if max(c.at_limit for c in cs) > threshold else joint
        parts = " | ".join(f"{c.at_lower:.1%} / {c.at_upper:.1%} | {c.near:.1%}" for c in cs)
        lines.append(f"| {side} | {name} | {parts} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="limit_audit", description=__doc__.split("\n")[0])
    parser.add_argument("bags", nargs="+", type=Path, help="rosbag2 folders with HandSkeleton topics")
    parser.add_argument("--thumb-split", nargs="+", choices=THUMB_SPLITS, default=list(THUMB_SPLITS))
    parser.add_argument("--near", type=float, default=NEAR_FRACTION, help="'near' band, fraction of range")
    parser.add_argument("--out", type=Path, default=None, help="also write the table here (markdown)")
    args = parser.parse_args(argv)
    if not 0.0 < args.near < 0.5:
        parser.error("--near must be in (0, 0.5)")
    from apr_learning.dataset.build import DatasetError

    try:
        rows = audit_bags(args.bags, args.thumb_split, args.near)
    except (DatasetError, ValueError) as exc:
        print(f"limit_audit: error: {exc}", file=sys.stderr)
        return 2
    md = markdown(rows, args.near)
    print(md)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
