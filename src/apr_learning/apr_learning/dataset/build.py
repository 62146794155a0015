"""Bags -> APR reference dataset: retarget, resample to 20 Hz, pool (Phi_t, Phi_t+1) of both hands.

    python -m apr_learning.dataset BAG... -o ref.npz [--topics T...] [--max-gap 0.15] [--plot out.png]
                                   [--repair]

Per hand topic of each bag (HandSkeleton: retargeted offline; JointState: read directly):
  1. drop frames that are untracked / not all-valid; NaN in a frame marked valid is an error
     (``--drop-nan`` treats such frames as invalid instead);
  2. split into segments wherever consecutive usable frames are more than ``max_gap`` apart (gaps
     are never bridged by a fake transition);
  3. resample each segment to the 20 Hz control rate by linear interpolation of the joint angles
     (the paper's 374 frames over 18.7 s is 20 Hz); segments shorter than two samples are dropped;
  4. Phi (41) per sample (``apr_hand.features.hand_features``) and transitions (T-1, 82).
All transitions of both hands are pooled in one (N, 82) float32 array, with metadata.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

import numpy as np
from apr_hand.constants import CONTROL_DT
from apr_hand.features import FEATURE_JOINT_INDEX, FEATURE_VERSION, V_MAX, hand_features, transitions
from apr_hand.spec import FEATURE_DIM, FEATURE_JOINTS, FINGERS, HAND_JOINTS, SIDES, TRANSITION_DIM
from apr_retarget.errors import RetargetInputError
from apr_retarget.retarget import check_thumb_split, retarget
from apr_retarget.thumb import DEFAULT_THUMB_SPLIT, THUMB_SPLITS
from apr_retarget.wrist import WRIST_ATTENUATION
from tqdm import tqdm

from apr_learning.dataset.bag_reader import (
    DatasetError,
    HandStream,
    NaNFrameError,
    read_hand_streams,
    readable_bag,
)

RATE_HZ: Final[float] = 1.0 / CONTROL_DT  # the policy's control rate, 20 Hz
MAX_GAP_S: Final[float] = 0.15  # > 4 frames lost at the Quest's ~30 Hz


class ReferenceDatasetError(DatasetError):
    """A reference .npz is missing, malformed or of another feature version."""


@dataclass
class Segment:
    """One contiguous 20 Hz piece of one hand."""

    side: str
    source: str
    t: np.ndarray  # (T,) s
    q24: np.ndarray  # (T, 24)
    phi: np.ndarray  # (T, 41)


@dataclass
class Dataset:
    """The pooled transitions, which hand and segment each came from, metadata, and the segments."""

    transitions: np.ndarray
    hand: np.ndarray  # (N,) 0 left, 1 right
    segment: np.ndarray  # (N,) segment index
    metadata: dict
    segments: list[Segment] = field(default_factory=list)


def split_segments(stamps: np.ndarray, max_gap: float) -> list[np.ndarray]:
    """Index arrays of the runs of ``stamps`` (sorted) with no step longer than ``max_gap``."""
    if len(stamps) == 0:
        return []
    cuts = np.nonzero(np.diff(stamps) > max_gap)[0] + 1
    return np.split(np.arange(len(stamps)), cuts)


def resample(t: np.ndarray, q: np.ndarray, rate: float = RATE_HZ) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of (T, n) samples at stamps t onto a uniform grid t0, t0 + 1/rate, ..."""
    n = int(np.floor((t[-1] - t[0]) * rate + 1e-9)) + 1
    grid = t[0] + np.arange(n) / rate
    return grid, np.stack([np.interp(grid, t, q[:, j]) for j in range(q.shape[1])], axis=1)


def _stream_angles(
    stream: HandStream, drop_nan: bool, thumb_split: str = DEFAULT_THUMB_SPLIT
) -> tuple[np.ndarray, np.ndarray, int]:
    """Usable (stamps, q24) of a stream and the number of NaN frames dropped."""
    data = stream.positions if stream.positions is not None else stream.q24
    finite = np.isfinite(data.reshape(len(data), -1)).all(axis=1)
    bad = stream.valid & ~finite
    if bad.any() and not drop_nan:
        i = int(np.nonzero(bad)[0][0])
        raise NaNFrameError(
            f"{stream.bag}: {stream.topic} has {int(bad.sum())} frame(s) marked valid with NaN/inf values "
            f"(first: message {i}, stamp {stream.stamps[i]:.3f} s); re-record, or pass --drop-nan to treat "
            "them as invalid frames (gaps)"
        )
    use = stream.valid & finite
    stamps = stream.stamps[use]
    keep = np.concatenate([[True], np.diff(stamps) > 0]) if len(stamps) else np.zeros(0, bool)  # dup stamps
    stamps = stamps[keep]
    if stream.positions is not None:
        q = (
            retarget(stream.positions[use][keep], stream.side, thumb_split=thumb_split)
            if len(stamps)
            else np.zeros((0, 24))
        )
    else:
        q = stream.q24[use][keep]
    return stamps, q, int(bad.sum())


def build_dataset(
    bags: list[Path | str],
    topics: list[str] | None = None,
    rate: float = RATE_HZ,
    max_gap: float = MAX_GAP_S,
    drop_nan: bool = False,
    repair: bool = False,
    thumb_split: str = DEFAULT_THUMB_SPLIT,
) -> Dataset:
    """Read, retarget, segment, resample and pool every hand topic of ``bags`` (see module doc).
    ``repair``: an interrupted recording is read from its repaired copy (apr_capture.bag_repair).
    ``thumb_split``: how skeleton topics' THJ4 + THJ3 is shared (``apr_retarget.thumb.THUMB_SPLITS``)."""
    try:
        check_thumb_split(thumb_split)
    except RetargetInputError as exc:
        raise DatasetError(str(exc)) from exc
    if max_gap <= 1.0 / rate:
        raise DatasetError(f"max_gap ({max_gap} s) must exceed the sample period 1/rate = {1 / rate} s")
    segments: list[Segment] = []
    per_topic: dict[str, dict] = {}
    bags = [readable_bag(b, repair) for b in bags]
    for bag in tqdm(bags, desc="bags", disable=len(bags) < 2):
        for stream in read_hand_streams(bag, topics):
            stamps, q, n_nan = _stream_angles(stream, drop_nan, thumb_split)
            info = {
                "side": stream.side,
                "type": stream.msgtype,
                "messages": int(len(stream.stamps)),
                "invalid": int((~stream.valid).sum()),
                "nan_dropped": n_nan,
                "segments": 0,
                "short_segments_dropped": 0,
                "frames": 0,
                "transitions": 0,
            }
            for idx in split_segments(stamps, max_gap):
                grid, qs = resample(stamps[idx], q[idx], rate)
                if len(grid) < 2:
                    info["short_segments_dropped"] += 1
                    continue
                phi = hand_features(stream.side, qs, 1.0 / rate)
                segments.append(Segment(stream.side, f"{bag}:{stream.topic}", grid, qs, phi))
                info["segments"] += 1
                info["frames"] += len(grid)
                info["transitions"] += len(grid) - 1
            per_topic[f"{bag}:{stream.topic}"] = info
    if not segments:
        raise DatasetError(
            f"no usable segment in {[str(b) for b in bags]} (every frame invalid, or every run shorter than "
            f"two 1/{rate:g} s samples): record longer, or raise --max-gap"
        )
    parts = [transitions(s.phi) for s in segments]
    tr = np.concatenate(parts).astype(np.float32)
    hand = np.concatenate(
        [np.full(len(p), SIDES.index(s.side), np.int8) for p, s in zip(parts, segments, strict=True)]
    )
    seg = np.concatenate([np.full(len(p), k, np.int32) for k, p in enumerate(parts)])
    definition = {"feature_version": FEATURE_VERSION, "rate_hz": rate, "joint_list": list(FEATURE_JOINTS)}
    digest = hashlib.sha256(json.dumps(definition, sort_keys=True).encode())
    digest.update(np.ascontiguousarray(tr).tobytes())
    metadata = {
        "source_bags": [str(b) for b in bags],
        "topics": per_topic,
        "counts": {
            "transitions": int(len(tr)),
            "left": int((hand == 0).sum()),
            "right": int((hand == 1).sum()),
            "segments": len(segments),
            "frames": int(sum(len(s.t) for s in segments)),
            "messages": int(sum(v["messages"] for v in per_topic.values())),
        },
        "rate_hz": rate,
        "max_gap_s": max_gap,
        "joint_list": list(FEATURE_JOINTS),
        "hand_joints": list(HAND_JOINTS),
        "feature_version": FEATURE_VERSION,
        "feature_dim": FEATURE_DIM,
        "transition_dim": TRANSITION_DIM,
        "v_max": V_MAX,
        "wrist_attenuation": WRIST_ATTENUATION,
        "thumb_split": thumb_split,
        "content_hash": "sha256:" + digest.hexdigest(),
    }
    return Dataset(tr, hand, seg, metadata, segments)


def save_dataset(ds: Dataset, path: Path | str) -> None:
    """Write transitions, hand/segment ids and JSON metadata to an .npz."""
    np.savez_compressed(
        path, transitions=ds.transitions, hand=ds.hand, segment=ds.segment, metadata=json.dumps(ds.metadata)
    )


MAX_REFERENCE_BYTES: Final[int] = 2**30  # uncompressed; the paper's set is ~120 kB
# What numpy / zipfile / zlib raise on a damaged archive (an unknown compression method included).
_BROKEN_ARCHIVE: Final[tuple[type[BaseException], ...]] = (
    KeyError, ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error, NotImplementedError,
    RecursionError,
)  # fmt: skip


def _check_archive_size(path: Path) -> None:
    """Refuse an .npz whose members declare more than ``MAX_REFERENCE_BYTES`` (a zip bomb) before
    numpy inflates any of it (zipfile never yields more than a member declares)."""
    try:
        with zipfile.ZipFile(path) as zf:
            declared = sum(info.file_size for info in zf.infolist())
    except _BROKEN_ARCHIVE as exc:
        raise ReferenceDatasetError(
            f"{path}: not a reference dataset (not an .npz: {exc}); rebuild it"
        ) from exc
    if declared > MAX_REFERENCE_BYTES:
        raise ReferenceDatasetError(
            f"{path}: its arrays declare {declared} bytes, more than {MAX_REFERENCE_BYTES}: not a reference "
            "dataset; rebuild it"
        )


def load_reference(path: Path | str) -> tuple[np.ndarray, dict]:
    """(transitions (N, 82) float32, metadata dict) of a reference .npz written by this module.

    The file is data from anywhere (docs/security.md): no pickles, bounded size, finite real numbers
    of the right shape and a JSON-object metadata of this feature version, else ReferenceDatasetError."""
    path = Path(path)
    if not path.is_file():
        raise ReferenceDatasetError(
            f"{path}: no such file; build it with `python -m apr_learning.dataset BAG -o {path}`"
        )
    _check_archive_size(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            raw, meta_text = z["transitions"], z["metadata"]
            if raw.dtype.kind not in "iuf":
                raise ReferenceDatasetError(
                    f"{path}: transitions have dtype {raw.dtype}, expected real numbers (float32)"
                )
            with np.errstate(over="ignore"):  # values beyond float32 become inf, refused below
                tr = raw.astype(np.float32)
            meta = json.loads(str(meta_text))
    except ReferenceDatasetError:
        raise
    except _BROKEN_ARCHIVE as exc:
        raise ReferenceDatasetError(f"{path}: not a reference dataset ({exc}); rebuild it") from exc
    if not isinstance(meta, dict):
        raise ReferenceDatasetError(
            f"{path}: metadata is a {type(meta).__name__}, not a JSON object; rebuild it"
        )
    if tr.ndim != 2 or tr.shape[1] != TRANSITION_DIM:
        raise ReferenceDatasetError(
            f"{path}: transitions have shape {tr.shape}, expected (N, {TRANSITION_DIM})"
        )
    if not np.isfinite(tr).all():
        raise ReferenceDatasetError(
            f"{path}: {int((~np.isfinite(tr)).sum())} transition values are NaN/inf (float32); rebuild it"
        )
    if meta.get("feature_version") != FEATURE_VERSION:
        raise ReferenceDatasetError(
            f"{path}: feature version {meta.get('feature_version')!r} != {FEATURE_VERSION!r}: rebuild it"
        )
    return tr, meta


def plot_dataset(ds: Dataset, path: Path | str) -> None:
    """PNG: joint-angle traces of the 18 feature joints per hand, and per-feature histograms (one
    heat-map row per feature of Phi: fraction of samples per bin)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(14, 12), gridspec_kw={"height_ratios": [1, 1, 1.5]})
    t0 = min(s.t[0] for s in ds.segments)
    for ax, side in zip(axes[:2], SIDES, strict=True):
        for n, s in enumerate(x for x in ds.segments if x.side == side):
            for k, j in enumerate(FEATURE_JOINT_INDEX):
                label = FEATURE_JOINTS[k] if n == 0 else None
                ax.plot(s.t - t0, s.q24[:, j], color=plt.cm.tab20(k % 20), lw=0.8, label=label)
        ax.set_title(f"{side} hand: feature joint angles (rad) at {ds.metadata['rate_hz']:g} Hz")
        ax.set_xlabel("t (s)")
        if ax.lines:
            ax.legend(ncol=9, fontsize=6, loc="upper right")
    phi = ds.transitions[:, :FEATURE_DIM]
    bins = np.linspace(-1.0, 1.0, 41)
    hist = np.stack([np.histogram(np.clip(phi[:, k], -1, 1), bins=bins)[0] for k in range(FEATURE_DIM)])
    hist = hist / max(1, len(phi))
    ax = axes[2]
    im = ax.imshow(hist, aspect="auto", cmap="viridis", extent=(-1, 1, FEATURE_DIM - 0.5, -0.5))
    names = (
        [f"q {j}" for j in FEATURE_JOINTS] + [f"qd {j}" for j in FEATURE_JOINTS] + [f"z {f}" for f in FINGERS]
    )
    ax.set_yticks(range(FEATURE_DIM), names, fontsize=6)
    ax.set_xlabel("feature value")
    ax.set_title("feature histograms (Phi_t of all transitions)")
    fig.colorbar(im, ax=ax, label="fraction of samples")
    c = ds.metadata["counts"]
    fig.suptitle(f"APR reference: {c['transitions']} transitions, {c['segments']} segments, "
                 f"{ds.metadata['content_hash'][:19]}")  # fmt: skip
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """CLI: bags -> reference .npz (+ optional plot)."""
    parser = argparse.ArgumentParser(
        prog="python -m apr_learning.dataset", description=__doc__.split("\n")[0]
    )
    parser.add_argument("bags", nargs="+", type=Path, help="rosbag2 directories")
    parser.add_argument("-o", "--output", type=Path, required=True, help="output .npz")
    parser.add_argument(
        "--topics", nargs="+", help="hand topics (default: each hand's skeleton, else joint_states topic)"
    )
    parser.add_argument("--rate", type=float, default=RATE_HZ, help="resampling rate, Hz (control rate)")
    parser.add_argument(
        "--max-gap", type=float, default=MAX_GAP_S, help="split segments at gaps longer than this (s)"
    )
    parser.add_argument(
        "--drop-nan", action="store_true", help="treat NaN frames as invalid instead of failing"
    )
    parser.add_argument("--plot", type=Path, help="write a PNG of joint traces and feature histograms")
    parser.add_argument(
        "--thumb-split",
        choices=THUMB_SPLITS,
        default=DEFAULT_THUMB_SPLIT,
        help="how the retargeter shares THJ4 + THJ3 (one axis): see apr_retarget.thumb",
    )
    parser.add_argument(
        "--repair",
        action="store_true",
        help="read an interrupted recording from its repaired copy BAG.repaired (made if missing)",
    )
    args = parser.parse_args(argv)
    try:
        ds = build_dataset(
            args.bags, args.topics, args.rate, args.max_gap, args.drop_nan, args.repair, args.thumb_split
        )
    except DatasetError as exc:
        print(f"error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    args.output.parent.mkdir(parents=True, exist_ok=True)
    save_dataset(ds, args.output)
    if args.plot:
        plot_dataset(ds, args.plot)
    c = ds.metadata["counts"]
    print(f"wrote {args.output}: {c['transitions']} transitions (left {c['left']}, right {c['right']}) from "
          f"{c['segments']} segment(s), {c['messages']} messages; {ds.metadata['content_hash']}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
