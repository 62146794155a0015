"""Benchmark: PianoEnv steps/s against the raw physics-only control-step rate of the same model.

Measured in one run, on one machine (CPU timings swing between runs, so only the ratios matter):

* physics only: 10 ``mj_step`` of the env's model per control step (one call with ``nstep=10``,
  as the env makes it), replaying the very controls the env applied from the same state (same
  contacts), no Python work besides the loop, timed in chunks alternating with the env's;
* env, closed-loop IK (the default): ``PianoEnv.step`` with PianoMime's QP prior solved every step
  from the simulator's state + observation + reward + the APR features;
* env, open-loop IK: the prior solved every step from its own last solution (an option);
* env, cached IK: a^IK reused from the first episode (an option);
* IK ms/step: one ``IKPrior.solve`` per control step on the song's targets;
* VecPianoEnv throughput with 1 and 2 workers, shared-memory processes (``shm``) against Ray
  actors (``ray``, a local Ray started here) in the same run, rounds alternating, stepped with
  ``step()`` and pipelined as the trainer steps them (two row groups, ``step_async``/``step_wait``;
  ``--no-ray`` skips the Ray rows), over a few envs per worker (``--ray-sizes``, default 2, 4, 8:
  a call's overhead amortises over the envs of a block; the paper runs 24 envs), with the Ray
  backend's ``--ray-transport`` (``auto``: its socket connections; ``ray``: actor calls), and a
  table of the Ray/shm ratios at the end (``--only-vec``: just these rows);
* RoboPianist 1.0.10's dm_control env with random actions, if a side venv has it
  (``--robopianist-python``; never installed into the project's .venv): a process of its own that
  steps on request, so its chunks alternate with the closed-loop env's (``--rp-rounds``) and the
  ratio of the two comes from the same minutes of the machine.

Goals (issue 29): closed-loop env ≥ 80 % of physics-only, cached a^IK ≥ 90 %, and the closed-loop
env ≥ 1.5× RoboPianist's env steps/s.

Usage: ``python bench/env_speed.py [--song stan --songs-dir ../shared/data/pianomime] [--steps 300]``
``--backend warp [--device cuda] [--worlds 256,1024,4096]``: the batched MuJoCo Warp env instead
(``bench/warp_speed.py``), against one PianoEnv on the same machine.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
from apr_hand.spec import ACTION_DIM
from apr_sim.env.config import EnvConfig
from apr_sim.env.piano_env import PianoEnv
from apr_sim.vec.ray_vec_env import TRANSPORTS
from apr_sim.vec.vec_env import VecPianoEnv
from apr_sim.world.ik import IKPrior

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SONGS = REPO.parent / "shared" / "data" / "pianomime"

# Runs in the side venv: one line "N" on stdin -> N random-action steps -> their seconds on stdout.
_RP_SNIPPET = """
import sys, time, numpy as np
from robopianist import suite
env = suite.load("RoboPianist-debug-TwinkleTwinkleRousseau-v0", seed=0)
spec = env.action_spec()
rng = np.random.default_rng(0)
env.reset()
print("ready", flush=True)
for line in sys.stdin:
    n = int(line)
    t0 = time.perf_counter()
    for _ in range(n):
        ts = env.step(rng.uniform(spec.minimum, spec.maximum).astype(spec.dtype))
        if ts.last():
            env.reset()
    print(time.perf_counter() - t0, flush=True)
"""
GOALS = {"env, closed-loop IK": 0.8, "env, cached a^IK": 0.9}  # of physics-only (issue 29)
RP_GOAL = 1.5  # closed-loop env steps/s over RoboPianist's


def paired_rates(env: PianoEnv, steps: int, chunk: int = 25) -> tuple[float, float]:
    """(env steps/s, physics-only control steps/s), measured in alternating chunks.

    Each chunk: snapshot the env's physics state, run ``chunk`` env steps (zero residual, so the
    IK prior plays) recording the controls it applied, then replay those controls from the
    snapshot with bare ``mj_step`` (same model, same contacts). Alternating keeps background load
    on a shared machine from favouring either side.
    """
    model = env.model
    bare = mujoco.MjData(model)
    ctrls = np.empty((chunk, model.nu))
    t_env = t_phys = 0.0
    n = 0
    env.reset(seed=0)
    while n < steps:
        if env.t + chunk > env.num_steps:
            env.reset(seed=0)
        bare.qpos[:], bare.qvel[:], bare.act[:] = env.data.qpos, env.data.qvel, env.data.act
        bare.time = env.data.time
        t0 = time.perf_counter()
        for i in range(chunk):
            env.step(env.prior_residual())
            ctrls[i] = env.data.ctrl
        t_env += time.perf_counter() - t0
        t0 = time.perf_counter()
        for ctrl in ctrls:
            bare.ctrl[:] = ctrl
            mujoco.mj_step(model, bare, nstep=env.n_substeps)  # the env's own call (MujocoPhysics.step)
        t_phys += time.perf_counter() - t0
        n += chunk
    return n / t_env, n / t_phys


def ik_ms_per_step(env: PianoEnv, steps: int) -> float:
    ik = IKPrior(env.config.ik, model=env.ik.model)
    ik.reset(env.start_pose())
    n = min(steps, env.num_steps)
    t0 = time.perf_counter()
    for t in range(n):
        ik.solve(env.targets[t])
    return 1e3 * (time.perf_counter() - t0) / n


def vec_rate(song, songs_dir, num_workers: int, envs_per_worker: int, steps: int) -> float:
    with VecPianoEnv(song, envs_per_worker * num_workers, num_workers, songs_dir) as vec:
        return timed_steps(vec, steps)


def timed_steps(vec, steps: int) -> float:
    """Env steps/s of ``steps`` zero-residual steps after a reset and one warm-up step."""
    vec.reset(seed=0)
    zero = np.zeros((vec.num_envs, ACTION_DIM), dtype=np.float32)
    vec.step(zero)  # warm-up: first-episode IK caches are built on reset
    t0 = time.perf_counter()
    for _ in range(steps):
        vec.step(zero)
    return vec.num_envs * steps / (time.perf_counter() - t0)


def timed_pipelined_steps(vec, steps: int, groups: int = 2) -> float:
    """Env steps/s stepping ``groups`` row groups as the pipelined rollout does (``apr_learning.
    collect``): each group's next step is sent as soon as its last one is back, so a call is always
    in flight and the round trip to a worker overlaps the other group's step."""
    vec.reset(seed=0)
    bounds = np.linspace(0, vec.num_envs, groups + 1).round().astype(int)
    rows = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    zeros = {g.start: np.zeros((g.stop - g.start, ACTION_DIM), dtype=np.float32) for g in rows}
    for g in rows:
        vec.step_async(zeros[g.start], g)
    t0 = time.perf_counter()
    for _ in range(steps):
        for g in rows:
            vec.step_wait(g)
            vec.step_async(zeros[g.start], g)
    elapsed = time.perf_counter() - t0
    for g in rows:
        vec.step_wait(g)
    return vec.num_envs * steps / elapsed


def backend_rates(
    song,
    songs_dir,
    num_workers: int,
    envs_per_worker: int,
    steps: int,
    rounds: int = 3,
    pipelined: bool = False,
    transport: str = "auto",
):
    """({backend: [steps/s per round]} for ``shm`` and ``ray``, the Ray backend's transport), both
    open at once, rounds alternating (so background load hits both alike); ``pipelined`` steps two
    row groups as the trainer does."""
    from apr_sim.vec.vec_backends import make_vec_env

    n = envs_per_worker * num_workers
    extra = {"shm": {}, "ray": {"transport": transport}}
    envs = {}
    try:
        for b in ("shm", "ray"):
            envs[b] = make_vec_env(b, song, n, num_workers, songs_dir, **extra[b])
        timed = timed_pipelined_steps if pipelined else timed_steps
        rates: dict[str, list[float]] = {b: [] for b in envs}
        for _ in range(rounds):
            for b, vec in envs.items():
                rates[b].append(timed(vec, steps))
        return rates, envs["ray"].transport
    finally:
        for vec in envs.values():
            vec.close()


class RoboPianistWorker:
    """RoboPianist's env in a side-venv process of its own, stepped ``n`` at a time on request."""

    def __init__(self, python: str) -> None:
        self.proc = subprocess.Popen(
            [python, "-c", _RP_SNIPPET], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True, env={**os.environ, "MUJOCO_GL": "egl"},
        )  # fmt: skip
        line = self.proc.stdout.readline().strip()
        if line != "ready":
            err = self.proc.stderr.read().strip().splitlines() or ["no output"]
            self.close()
            raise RuntimeError(err[-1])

    def rate(self, n: int) -> float:
        """Env steps/s of ``n`` random-action steps."""
        self.proc.stdin.write(f"{n}\n")
        self.proc.stdin.flush()
        return n / float(self.proc.stdout.readline())

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def env_rate(env: PianoEnv, n: int) -> float:
    """Env steps/s of ``n`` prior-playing steps (resetting at the song's end, outside the timing)."""
    elapsed = 0.0
    for _ in range(n):
        if env.t >= env.num_steps:
            env.reset(seed=0)
        residual = env.prior_residual()
        t0 = time.perf_counter()
        env.step(residual)
        elapsed += time.perf_counter() - t0
    return n / elapsed


def robopianist_rows(args) -> None:
    """Closed-loop env vs RoboPianist's env, chunks of ``args.steps`` alternating over ``args.rp_rounds``."""
    if not Path(args.robopianist_python).is_file():
        print(f"  RoboPianist 1.0.10: skipped: no side venv at {args.robopianist_python} "
              "(pip install robopianist==1.0.10 there)")  # fmt: skip
        return
    try:
        rp = RoboPianistWorker(args.robopianist_python)
    except RuntimeError as exc:
        print(f"  RoboPianist 1.0.10: skipped: {exc}")
        return
    try:
        env = PianoEnv(args.song, songs_dir=args.songs_dir)
        env.reset(seed=0)
        rp.rate(20), env_rate(env, 20)  # warm-up
        ours, theirs = [], []
        for _ in range(args.rp_rounds):
            ours.append(env_rate(env, args.steps))
            theirs.append(rp.rate(args.steps))
    finally:
        rp.close()
    ratios = np.array(ours) / np.array(theirs)
    verdict = "meets" if np.median(ratios) >= RP_GOAL else "below"
    print(
        f"  RoboPianist 1.0.10 dm_control env (side venv, random actions) vs closed-loop env, "
        f"{args.rp_rounds} alternating rounds of {args.steps} steps: {np.median(theirs):.0f} vs "
        f"{np.median(ours):.0f} env steps/s -> {np.median(ratios):.2f}x (range {ratios.min():.2f}-"
        f"{ratios.max():.2f}; {verdict} the {RP_GOAL}x goal)"
    )


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if "--backend" in argv and argv[argv.index("--backend") + 1 :][:1] == ["warp"]:
        import warp_speed  # bench/ is on sys.path when this file runs

        warp_speed.main(argv)
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--song", default="stan")
    parser.add_argument("--songs-dir", default=str(DEFAULT_SONGS) if DEFAULT_SONGS.is_dir() else None)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--no-vec", action="store_true", help="skip the VecPianoEnv rows")
    parser.add_argument("--no-ray", action="store_true", help="skip the Ray env backend rows")
    parser.add_argument(
        "--only-vec",
        action="store_true",
        help="only the VecPianoEnv and Ray rows (no single env, IK, RoboPianist)",
    )
    parser.add_argument(
        "--ray-sizes", default="2,4,8", help="envs per worker of the shm-vs-ray rows (comma-separated)"
    )
    parser.add_argument("--ray-transport", default="auto", choices=TRANSPORTS)
    parser.add_argument(
        "--rounds", type=int, default=5, help="alternating shm/ray rounds per Ray row (median)"
    )
    parser.add_argument(
        "--ray-workers", default="1,2", help="workers of the shm-vs-ray rows (comma-separated)"
    )
    parser.add_argument("--robopianist-python", default="/tmp/rp-venv/bin/python")
    parser.add_argument("--rp-rounds", type=int, default=5, help="alternating rounds against RoboPianist")
    parser.add_argument("--backend", default="cpu", choices=("cpu", "warp"), help="warp: bench/warp_speed.py")
    args = parser.parse_args(argv)
    if not args.only_vec:
        single_env_rows(args)
    if not args.no_vec:
        for workers in (1, 2):
            r = vec_rate(args.song, args.songs_dir, workers, 2, max(args.steps // 3, 20))
            print(f"  VecPianoEnv {workers} worker(s) x 2 envs: {r:6.0f} env steps/s")
    if not args.no_vec and not args.no_ray:
        ray_rows(args)
    if not args.only_vec:
        robopianist_rows(args)
    sys.stdout.flush()


def ray_rows(args) -> None:
    """shm vs ray rows for every (mode, workers, envs per worker), then the table of ratios."""
    sizes = [int(x) for x in args.ray_sizes.split(",")]
    worker_counts = [int(x) for x in args.ray_workers.split(",")]
    table = []
    for pipelined in (False, True):
        mode = "pipelined (2 row groups, as the trainer)" if pipelined else "synchronous step()"
        for workers in worker_counts:
            for epw in sizes:
                steps = max(args.steps // epw, 20)  # vec steps per round: ~args.steps env steps per worker
                rates, transport = backend_rates(
                    args.song,
                    args.songs_dir,
                    workers,
                    epw,
                    steps,
                    rounds=args.rounds,
                    pipelined=pipelined,
                    transport=args.ray_transport,
                )
                shm, ray_ = (float(np.median(rates[b])) for b in ("shm", "ray"))
                rounds = " ".join(f"{r / s:.0%}" for s, r in zip(rates["shm"], rates["ray"], strict=True))
                verdict = "meets" if ray_ >= 0.8 * shm else "below"
                print(
                    f"  {workers} worker(s) x {epw} envs, {mode}, shm vs ray backend ({transport} transport,"
                    f" median of {len(rates['shm'])} alternating rounds): {shm:6.0f} vs {ray_:6.0f}"
                    f" env steps/s "
                    f"-> ray {ray_ / shm:5.1%} ({verdict} the 80 % goal; per round {rounds})",
                    flush=True,
                )
                table.append((workers, epw, "pipelined" if pipelined else "step()", shm, ray_))
    print(f"  Ray/shm env steps/s, this run ({args.ray_transport} transport):")
    print(f"    {'workers':>7} {'envs/worker':>11} {'mode':>9} {'shm':>7} {'ray':>7} {'ray/shm':>7}")
    for workers, epw, mode, shm, ray_ in table:
        print(f"    {workers:>7} {epw:>11} {mode:>9} {shm:7.0f} {ray_:7.0f} {ray_ / shm:7.1%}")


def single_env_rows(args) -> None:
    closed = PianoEnv(args.song, songs_dir=args.songs_dir)
    live = PianoEnv(args.song, songs_dir=args.songs_dir, config=EnvConfig(ik_loop="open"))
    cached = PianoEnv(args.song, songs_dir=args.songs_dir, config=EnvConfig(ik_loop="cached"))
    cached.reset(seed=0)  # builds the a^IK cache outside the timing
    print(f"song={live.song.name} steps={args.steps}, one process; env and physics in alternating chunks")
    runs = ((closed, "env, closed-loop IK"), (live, "env, open-loop IK"), (cached, "env, cached a^IK"))
    for env, label in runs:
        r_env, r_phys = paired_rates(env, args.steps)
        ratio = r_env / r_phys
        goal = GOALS.get(label)
        verdict = "" if goal is None else f" ({'meets' if ratio >= goal else 'below'} the {goal:.0%} goal)"
        print(
            f"  {label:<20}: {r_env:6.0f} steps/s vs physics-only {r_phys:6.0f} control steps/s"
            f" -> ratio {ratio:5.1%}{verdict}"
        )
    cfg = live.config.ik
    ik_ms = ik_ms_per_step(live, args.steps)
    print(f"  IK prior solve      : {ik_ms:6.2f} ms/step ({cfg.solver}, {cfg.iterations} QP/step)")


if __name__ == "__main__":
    main()
