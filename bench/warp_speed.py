"""Benchmark: WarpPianoEnv env steps/s at N batched worlds against one PianoEnv, same machine, same run.

Rows: the C MuJoCo ``PianoEnv`` (closed-loop IK, the default env) as the baseline, then
``WarpPianoEnv`` on ``--device`` at each ``--worlds`` N: env steps/s = N × control steps / s, the
share of a step spent in the batched IK, the ratio against the baseline, the seconds to build the
env and take its first step (which compiles what Warp's kernel cache lacks and captures the CUDA
graph; not in the rate) and, on cuda, the device memory the N worlds take. ``--host-memory``
instead builds a CPU env of each size in a fresh process and prints its peak memory, whose slope
is what a world costs on any device. ``--count-ops`` counts, with torch's profiler, the torch ops
that launch work in a control step of a CPU env (each one at least one kernel launch on a GPU).

Usage: ``python bench/env_speed.py --backend warp [--device cuda] [--worlds 256,1024,4096]``
(or this file directly, same flags).
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch
from apr_hand.spec import ACTION_DIM
from apr_sim.env.piano_env import PianoEnv

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SONGS = REPO.parent / "shared" / "data" / "pianomime"


def cpu_rate(song: str, songs_dir: str | None, steps: int) -> float:
    """Control steps/s of one PianoEnv playing the prior with a small random residual."""
    env = PianoEnv(song, songs_dir=songs_dir)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(steps):
        *_, term, _, _ = env.step(env.prior_residual() + rng.normal(0, 0.1, ACTION_DIM))
        if term:
            env.reset(seed=0)
    return steps / (time.perf_counter() - t0)


def warp_rate(
    song: str, songs_dir: str | None, worlds: int, steps: int, device: str
) -> tuple[float, float, float, float | None]:
    """(env steps/s, IK share of the step time, seconds to build the env and take its first step,
    device memory it took in GiB (cuda only: the drop in free memory, Warp's arrays and torch's))
    of WarpPianoEnv with ``worlds`` worlds."""
    from apr_sim.batched.warp_env import WarpPianoEnv

    free_before = torch.cuda.mem_get_info()[0] if device.startswith("cuda") else None
    t_build = time.perf_counter()
    env = WarpPianoEnv(song, worlds, songs_dir=songs_dir, device=device)
    gen = torch.Generator(device=env.device).manual_seed(0)
    residual = torch.zeros(worlds, ACTION_DIM, device=env.device)
    env.step_tensors(residual)  # compile / capture outside the timing
    sync(device)
    build_s = time.perf_counter() - t_build
    memory = None if free_before is None else (free_before - torch.cuda.mem_get_info()[0]) / 2**30
    ik_time = [0.0]
    solve = env.ik.solve

    def timed_solve(*a, **k):
        sync(device)
        t = time.perf_counter()
        out = solve(*a, **k)
        sync(device)
        ik_time[0] += time.perf_counter() - t
        return out

    env.ik.solve = timed_solve
    sync(device)
    t0 = time.perf_counter()
    for _ in range(steps):
        residual = 0.1 * torch.randn(worlds, ACTION_DIM, generator=gen, device=env.device)
        env.step_tensors(residual)
    sync(device)
    elapsed = time.perf_counter() - t0
    env.close()
    return worlds * steps / elapsed, ik_time[0] / elapsed, build_s, memory


def host_memory_mib(song: str, songs_dir: str | None, worlds: int) -> float:
    """Peak resident memory (MiB) of a fresh process that builds a CPU WarpPianoEnv of ``worlds``
    worlds and steps it once: its slope over N is what a world costs (the same arrays a GPU holds)."""
    cmd = [sys.executable, __file__, "--probe-memory", str(worlds), "--song", song]
    if songs_dir:
        cmd += ["--songs-dir", songs_dir]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return float(out.strip().splitlines()[-1])


def _probe_memory(song: str, songs_dir: str | None, worlds: int) -> None:
    from apr_sim.batched.warp_env import WarpPianoEnv

    env = WarpPianoEnv(song, worlds, songs_dir=songs_dir, device="cpu")
    env.step_tensors(torch.zeros(worlds, ACTION_DIM))
    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)  # KiB on Linux


_VIEW_OPS = frozenset(
    f"aten::{name}"
    for name in (
        "unsqueeze squeeze view reshape expand transpose select slice t as_strided permute flatten alias "
        "detach lift_fresh result_type _unsafe_view size unbind item _local_scalar_dense is_nonzero"
    ).split()
)
"""Top-level torch ops that only make views or read a scalar (no kernel of their own on a GPU)."""


def torch_ops_per_step(song: str, songs_dir: str | None, worlds: int, steps: int) -> tuple[float, float]:
    """(torch ops that launch work, IK factorisations) per control step of a CPU WarpPianoEnv,
    counted by torch's profiler after 30 warm-up steps: each such op is at least one kernel launch
    on a GPU, whatever N is, so their count is the step's launch budget."""
    from apr_sim.batched.warp_env import WarpPianoEnv
    from torch.profiler import ProfilerActivity, profile

    env = WarpPianoEnv(song, worlds, songs_dir=songs_dir, device="cpu")
    gen = torch.Generator().manual_seed(0)
    for _ in range(30):
        env.step_tensors(0.1 * torch.randn(worlds, ACTION_DIM, generator=gen))
    factorisations = 0
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            env.step_tensors(0.1 * torch.randn(worlds, ACTION_DIM, generator=gen))
            factorisations += env.ik.last_iterations
    ops = [e for e in prof.events() if e.cpu_parent is None and e.name.startswith("aten::")]
    return sum(e.name not in _VIEW_OPS for e in ops) / steps, factorisations / steps


def sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", default="warp", choices=("warp",))
    parser.add_argument("--song", default="stan")
    parser.add_argument("--songs-dir", default=str(DEFAULT_SONGS) if DEFAULT_SONGS.is_dir() else None)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument(
        "--worlds", default=None, help="comma-separated world counts (cuda: 256,1024,4096; cpu: 2,4)"
    )
    parser.add_argument(
        "--steps", type=int, default=None, help="timed control steps per size (cuda: 50; cpu: 5)"
    )
    parser.add_argument("--cpu-steps", type=int, default=200, help="timed steps of the PianoEnv baseline")
    parser.add_argument(
        "--host-memory", action="store_true",
        help="instead: peak host memory of a CPU env at each --worlds N, one fresh process each",
    )  # fmt: skip
    parser.add_argument(
        "--count-ops", action="store_true",
        help="instead: torch ops that launch work per control step of a CPU env at each --worlds N",
    )  # fmt: skip
    parser.add_argument("--probe-memory", type=int, default=None, help=argparse.SUPPRESS)
    args, _ = parser.parse_known_args(argv)
    if args.probe_memory is not None:
        _probe_memory(args.song, args.songs_dir, args.probe_memory)
        return
    if args.count_ops:
        for n in (int(x) for x in (args.worlds or "16").split(",")):
            ops, fact = torch_ops_per_step(args.song, args.songs_dir, n, args.steps or 10)
            print(
                f"  WarpPianoEnv cpu x {n:5d} worlds: {ops:6.0f} torch ops a step, "
                f"{fact:4.1f} IK factorisations a step"
            )
        return
    if args.host_memory:
        sizes = [int(x) for x in (args.worlds or "2,66,130").split(",")]
        peaks = [host_memory_mib(args.song, args.songs_dir, n) for n in sizes]
        for n, peak in zip(sizes, peaks, strict=True):
            per_world = "" if n == sizes[0] else f" ({(peak - peaks[0]) / (n - sizes[0]):.2f} MiB a world)"
            print(f"  WarpPianoEnv cpu x {n:5d} worlds: peak host memory {peak:7.0f} MiB{per_world}")
        return
    on_gpu = args.device.startswith("cuda")
    # Warp on a CPU is for correctness (a control step of 2 worlds takes ~0.25 s): small defaults,
    # so that `make bench` finishes.
    args.worlds = args.worlds or ("256,1024,4096" if on_gpu else "2,4")
    args.steps = args.steps or (50 if on_gpu else 5)
    base = cpu_rate(args.song, args.songs_dir, args.cpu_steps)
    print(f"  PianoEnv (C MuJoCo, 1 env, this machine's CPU): {base:8.0f} env steps/s")
    for n in (int(x) for x in args.worlds.split(",")):
        rate, ik_share, build_s, memory = warp_rate(args.song, args.songs_dir, n, args.steps, args.device)
        mem = "" if memory is None else f", {memory:.1f} GiB"
        print(
            f"  WarpPianoEnv {args.device} x {n:5d} worlds: {rate:10.0f} env steps/s "
            f"({rate / base:7.1f}x PianoEnv; IK {100 * ik_share:4.1f} % of the step; "
            f"built and first step in {build_s:.1f} s{mem})",
            flush=True,
        )


if __name__ == "__main__":
    main()
