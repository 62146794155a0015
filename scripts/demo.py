"""`make demo`: the main job end to end on the embedded default, printing where every output is.

bundled synthetic reference bag → APR dataset → short `apr` and `pianomime` training runs on
Stan_1 (when a songs directory has it, else a built-in two-hand piece) → evaluation table, plots
and videos. Also replays the bundled capture through quest_bridge's input path into a fresh bag.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SONGS_DIR = REPO.parent / "shared" / "data" / "pianomime"
BUNDLED_BAG = REPO / "bags" / "synthetic_reference"
BUILTIN_TWO_HAND = "twinkle_two_hands"
# Training presets (apr_learning.rl.config): `demo` ≈ 15 min on 2 cores in all, `smoke` for the tests.
PRESETS = ("smoke", "demo", "cpu", "paper")


def run(step: str, cmd: list[str]) -> None:
    print(f"\n== {step}\n   $ {' '.join(cmd)}", flush=True)
    t0 = time.monotonic()
    subprocess.run(cmd, check=True, cwd=REPO)
    print(f"   ({time.monotonic() - t0:.0f} s)", flush=True)


def pick_song(songs_dir: Path | None) -> tuple[str, list[str]]:
    """Stan_1 (real human fingertip data) when a songs directory has it, else a built-in piece."""
    for d in [songs_dir, os.environ.get("APR_SONGS_DIR"), DEFAULT_SONGS_DIR]:
        if d and (Path(d) / "Stan_1" / "Stan_1.mid").is_file():
            return "stan", ["--songs-dir", str(d)]
    return BUILTIN_TWO_HAND, []


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--preset", choices=PRESETS, default="demo")
    parser.add_argument("--out", type=Path, default=None, help="output folder [out/demo-PRESET]")
    parser.add_argument("--songs-dir", type=Path, default=None)
    parser.add_argument("--song", default=None, help="override the song (default: stan if available)")
    parser.add_argument("--no-video", action="store_true")
    parser.add_argument("--capture-speed", type=float, default=1.0, help="replay speed of the capture step")
    args = parser.parse_args(argv)

    # One folder per preset: an interrupted demo resumes its runs, a longer preset starts anew.
    out: Path = args.out or REPO / "out" / f"demo-{args.preset}"
    out.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    song, song_args = pick_song(args.songs_dir)
    song = args.song or song
    preset = args.preset

    capture_dir = out / "capture"
    run(
        "replay the bundled capture through quest_bridge and record a bag",
        [py, "-m", "apr_capture.demo_capture", "--out", str(capture_dir), "--speed", str(args.capture_speed)],
    )
    ref = out / "reference.npz"
    run(
        "bundled reference bag → APR dataset",
        [
            py,
            "-m",
            "apr_learning.dataset",
            str(BUNDLED_BAG),
            "-o",
            str(ref),
            "--plot",
            str(out / "reference.png"),
        ],
    )
    checkpoints = []
    for method in ("apr", "pianomime"):
        run_dir = out / "runs" / method
        cmd = [
            py,
            "-m",
            "apr_learning.train",
            "--song",
            song,
            *song_args,
            "--method",
            method,
            "--reference",
            str(ref),
            "--out",
            str(run_dir),
            "--preset",
            preset,
        ]
        if (run_dir / "checkpoints").exists():
            cmd = [py, "-m", "apr_learning.train", "--resume", str(run_dir)]
        run(f"train `{method}` on {song} (preset {preset})", cmd)
        checkpoints += ["--checkpoint", str(run_dir / "policy.pt")]
    eval_dir = out / "evaluation"
    cmd = [
        py,
        "-m",
        "apr_learning.eval.evaluate",
        *checkpoints,
        "--song",
        song,
        *song_args,
        "--out",
        str(eval_dir),
        "--include-ik-prior",
    ]
    if args.no_video:
        cmd.append("--no-video")
    run("evaluate: Table III, learning curves, videos", cmd)

    print("\n== outputs")
    print(f"   recorded capture bag : {capture_dir}")
    print(f"   reference dataset    : {ref}  (plot: {out / 'reference.png'})")
    print(f"   training runs        : {out / 'runs'}  (tensorboard --logdir {out / 'runs'})")
    print(f"   evaluation           : {eval_dir}")
    for p in sorted(eval_dir.glob("*")):
        print(f"     {p.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
