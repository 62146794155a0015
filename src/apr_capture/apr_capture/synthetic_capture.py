"""Seeded synthetic "casual piano playing" capture in the bridge's wire format (SYNTHETIC data).

Stands in for the paper's Quest 3 clip (~18.7 s, ~30 Hz, both hands, 26 joints) where no headset is
available. Each hand rests in a pianist's arch over the keys, drifts along the keyboard, and
presses keys with one finger at a time (MCP + PIP flexion, DIP coupled at 2/3 PIP, neighbours
following slightly); the thumb abducts and flexes for its notes; the wrist pitches and yaws a
little; ~1 mm of tracker jitter is added. Output: JSON lines, one wire frame (both hands) a line.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Final

import numpy as np

from .hand_kinematics import HandPose, joint_radii, pose_in_world
from .wire import encode_frame, hand_to_wire

T0: Final[float] = 1_700_000_000.0  # fixed epoch start: the output does not depend on the clock
REST_MCP: Final[np.ndarray] = np.radians([22.0, 20.0, 22.0, 26.0])
REST_PIP: Final[np.ndarray] = np.radians([38.0, 42.0, 40.0, 36.0])
REST_ABD: Final[np.ndarray] = np.radians([6.0, 0.0, -5.0, -11.0])
REST_THUMB: Final[np.ndarray] = np.radians([12.0, 0.0, 12.0, 12.0])
KEYBOARD_Y: Final[float] = 0.82  # wrist height over the keys (OpenXR +Y up), metres
KEYBOARD_Z: Final[float] = -0.38  # wrist distance in front of the user (-Z forward), metres


def _bump(x: np.ndarray) -> np.ndarray:
    """Smooth 0 -> 1 -> 0 press profile on x in [0, 1] (raised cosine), 0 outside."""
    return np.where((x > 0) & (x < 1), 0.5 - 0.5 * np.cos(2 * np.pi * np.clip(x, 0, 1)), 0.0)


def _smooth_walk(rng: np.random.Generator, t: np.ndarray, scale: float, n: int = 4) -> np.ndarray:
    """A smooth random signal: a few sinusoids of random period (2-12 s) and phase."""
    out = np.zeros_like(t)
    for _ in range(n):
        period, phase = rng.uniform(2.0, 12.0), rng.uniform(0, 2 * np.pi)
        out += rng.uniform(0.3, 1.0) * np.sin(2 * np.pi * t / period + phase)
    return scale * out / n


def hand_trajectory(rng: np.random.Generator, t: np.ndarray, side: str) -> dict[str, np.ndarray]:
    """Joint angles and wrist motion of one hand over times ``t`` (radians, metres)."""
    n = len(t)
    mcp = np.tile(REST_MCP, (n, 1)) + _smooth_walk(rng, t, 0.08)[:, None]
    pip = np.tile(REST_PIP, (n, 1)) + _smooth_walk(rng, t, 0.10)[:, None]
    abd = np.tile(REST_ABD, (n, 1))
    thumb = np.tile(REST_THUMB, (n, 1))
    # Key presses: ~3.5 notes/s per hand, one finger each (0 = thumb), 0.18-0.35 s long.
    onset = 0.3
    while onset < t[-1]:
        finger, dur = rng.integers(0, 5), rng.uniform(0.18, 0.35)
        depth = rng.uniform(0.6, 1.0)
        press = _bump((t - onset) / dur) * depth
        lift = _bump((t - onset + 0.15) / 0.2) * 0.5 * depth  # raise the finger before striking
        if finger == 0:
            thumb[:, 0] += np.radians(18) * press
            thumb[:, 2] += np.radians(20) * press
            thumb[:, 3] += np.radians(15) * press
            thumb[:, 1] += np.radians(10) * (press - lift)
        else:
            i = finger - 1
            mcp[:, i] += np.radians(22) * press - np.radians(15) * lift
            pip[:, i] += np.radians(20) * press - np.radians(10) * lift
            for j in (i - 1, i + 1):  # neighbours follow a little (shared tendons)
                if 0 <= j < 4:
                    mcp[:, j] += np.radians(5) * press
        onset += rng.exponential(1 / 3.5) + 0.05
    sign = -1.0 if side == "left" else 1.0
    x = sign * 0.17 + _smooth_walk(rng, t, 0.10)  # drift along the keyboard
    wrist = np.stack(
        [x, KEYBOARD_Y + _smooth_walk(rng, t, 0.012), KEYBOARD_Z + _smooth_walk(rng, t, 0.02)], 1
    )
    return {
        "mcp": mcp,
        "pip": pip,
        "abd": abd,
        "thumb": thumb,
        "wrist": wrist,
        "pitch": np.radians(8.0) + _smooth_walk(rng, t, np.radians(10.0)),
        "yaw": _smooth_walk(rng, t, np.radians(12.0)),
        "roll": _smooth_walk(rng, t, np.radians(6.0)),
    }


def generate(
    seed: int = 0, duration_s: float = 20.0, rate_hz: float = 30.0, noise_m: float = 0.001
) -> Iterator[str]:
    """Yield wire frames (one JSON line each, both hands, 26 OpenXR joints, OpenXR axes)."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(duration_s * rate_hz))) / rate_hz
    traj = {side: hand_trajectory(rng, t, side) for side in ("left", "right")}
    radii = joint_radii()
    for k, tk in enumerate(t):
        hands = []
        for side in ("left", "right"):
            tr = traj[side]
            pose = HandPose(tr["mcp"][k], tr["pip"][k], tr["abd"][k], tr["thumb"][k])
            pos, quat = pose_in_world(pose, side, tr["wrist"][k], tr["pitch"][k], tr["yaw"][k], tr["roll"][k])
            pos = pos + rng.normal(0.0, noise_m, pos.shape) if noise_m > 0 else pos
            hands.append(hand_to_wire(side, pos, quat, radii, confidence=1.0))
        yield encode_frame(T0 + tk, hands, source="openxr", frame_id="quest_local_floor")


def write_capture(
    path: Path, seed: int = 0, duration_s: float = 20.0, rate_hz: float = 30.0, noise_m: float = 0.001
) -> Path:
    """Write the synthetic capture as JSON lines (header comment labels it synthetic)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = {
        "synthetic": True,
        "generator": "apr_capture.synthetic_capture",
        "seed": seed,
        "duration_s": duration_s,
        "rate_hz": rate_hz,
        "noise_m": noise_m,
    }
    with path.open("w") as fh:
        fh.write("# SYNTHETIC capture " + json.dumps(header) + "\n")
        for line in generate(seed, duration_s, rate_hz, noise_m):
            fh.write(line + "\n")
    return path


def main(argv: list[str] | None = None) -> None:
    """Console entry point: ``synthetic_capture --out capture.jsonl [--seed N] [--duration-s S]``."""
    ap = argparse.ArgumentParser(prog="synthetic_capture", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="JSON-lines file to write")
    ap.add_argument("--seed", type=int, default=0, help="random seed [0]")
    ap.add_argument("--duration-s", type=float, default=20.0, help="length in seconds [20]")
    ap.add_argument("--rate-hz", type=float, default=30.0, help="frame rate [30]")
    ap.add_argument("--noise-mm", type=float, default=1.0, help="tracker jitter sigma in mm [1]")
    args = ap.parse_args(argv)
    path = write_capture(args.out, args.seed, args.duration_s, args.rate_hz, args.noise_mm / 1000)
    print(f"wrote SYNTHETIC capture {path}")


if __name__ == "__main__":
    main()
