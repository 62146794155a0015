"""A reference whose answer is known: Φ transitions of the IK prior's own rollouts, optionally under a
fixed residual offset, saved in the reference-dataset format (``load_reference`` reads it).

    python -m apr_learning.dataset.rollout_reference --song stan --songs-dir D -o ref_prior.npz
    python -m apr_learning.dataset.rollout_reference --song stan --songs-dir D -o ref_offset.npz \\
        --offset A_FFJ3=1 --offset A_MFJ3=1 [--seeds 0 1] [--max-steps N]

Trained against the first, APR's discriminator faces the prior's own posture: its held-out accuracy
should stay near 0.5 and APR should end where PianoMime ends. The second is a posture a residual
policy can reach by construction (δa held at the offset on both hands, every step), so over
training the policy's Φ should move toward it and D's accuracy fall. ``--offset ACT=V`` sets
actuator ACT's residual (``apr_hand.spec.ACTUATORS``, unprefixed, both hands) to V ∈ [-1, 1].
The files are labelled ``synthetic: true`` with their source in the metadata.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from apr_hand.features import FEATURE_VERSION, transitions
from apr_hand.spec import ACTUATORS, FEATURE_DIM, FEATURE_JOINTS, NUM_ACTUATORS_PER_HAND, SIDES

from apr_learning.dataset.build import Dataset, DatasetError, save_dataset


def parse_offsets(items: Sequence[str]) -> dict[str, float]:
    """``["A_FFJ3=1", ...]`` -> {actuator: value}; DatasetError naming a bad item and the choices."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            v = float(value)
        except ValueError:
            v = float("nan")
        if not sep or name not in ACTUATORS or not -1.0 <= v <= 1.0:
            raise DatasetError(
                f"--offset {item!r}: give ACTUATOR=VALUE with VALUE in [-1, 1] and ACTUATOR one of "
                f"{', '.join(ACTUATORS)}"
            )
        out[name] = v
    return out


def offset_residual(base: np.ndarray, offsets: dict[str, float]) -> np.ndarray:
    """``base`` (47,) with each offset actuator's residual set on both hands."""
    residual = np.array(base, dtype=np.float32, copy=True)
    for name, value in offsets.items():
        k = ACTUATORS.index(name)
        for h in range(len(SIDES)):
            residual[h * NUM_ACTUATORS_PER_HAND + k] = value
    return residual


def prior_with_offsets(env, offsets: dict[str, float]) -> Callable[[], np.ndarray]:
    """The residual of every step: the IK prior's (``env.prior_residual()``) with ``offsets`` held."""
    return lambda: offset_residual(env.prior_residual(), offsets)


def rollout_phi(env, offsets: dict[str, float], seed: int, max_steps: int | None) -> np.ndarray:
    """(T + 1, 2, 41) Φ of both hands over one episode (the reset frame included)."""
    from apr_sim.env.episode import play

    residual = prior_with_offsets(env, offsets)
    episode = play(env, lambda _obs: residual(), seed=seed, max_steps=max_steps)
    frames = [episode.reset_info["apr_features"]] + [i["apr_features"] for i in episode.infos]
    return np.stack([np.asarray(f, dtype=np.float64) for f in frames])


def build_rollout_reference(
    song: str, songs_dir: str | None, offsets: dict[str, float], seeds: Sequence[int], max_steps: int | None
) -> Dataset:
    """The known-answer reference: per seed and hand, the transitions (Φ_t, Φ_t+1) of one episode."""
    from apr_sim.env.piano_env import PianoEnv

    env = PianoEnv(song, songs_dir=songs_dir)
    parts, hands, segments = [], [], []
    for seed in seeds:
        phi = rollout_phi(env, offsets, seed, max_steps)
        for h in range(len(SIDES)):
            tr = transitions(phi[:, h])
            parts.append(tr)
            hands.append(np.full(len(tr), h, np.int8))
            segments.append(np.full(len(tr), len(segments), np.int32))
    tr = np.concatenate(parts).astype(np.float32)
    source = {"song": song, "offsets": offsets, "seeds": list(seeds), "max_steps": max_steps}
    digest = hashlib.sha256(json.dumps(source, sort_keys=True).encode())
    digest.update(tr.tobytes())
    metadata = {
        "synthetic": True,
        "source": "IK prior rollout" + (" under a fixed residual offset" if offsets else ""),
        "rollout": source,
        "feature_version": FEATURE_VERSION,
        "feature_dim": FEATURE_DIM,
        "joint_list": list(FEATURE_JOINTS),
        "counts": {"transitions": int(len(tr)), "segments": len(parts)},
        "content_hash": "sha256:" + digest.hexdigest(),
    }
    return Dataset(tr, np.concatenate(hands), np.concatenate(segments), metadata)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rollout_reference", description=__doc__.split("\n")[0])
    parser.add_argument("--song", default="stan")
    parser.add_argument("--songs-dir", default=None)
    parser.add_argument("-o", "--output", type=Path, required=True, help="output .npz")
    parser.add_argument("--offset", action="append", default=[], help="ACTUATOR=VALUE (repeatable)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="env reset seeds, one episode each")
    parser.add_argument("--max-steps", type=int, default=None)
    args = parser.parse_args(argv)
    try:
        ds = build_rollout_reference(args.song, args.songs_dir, parse_offsets(args.offset), args.seeds,
                                     args.max_steps)  # fmt: skip
    except DatasetError as exc:
        print(f"rollout_reference: error: {exc}", file=sys.stderr)
        return 2
    args.output.parent.mkdir(parents=True, exist_ok=True)
    save_dataset(ds, args.output)
    print(f"wrote {args.output}: {len(ds.transitions)} transitions ({ds.metadata['source']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
