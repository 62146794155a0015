"""The experiment grid: songs × methods × seeds of ``apr_learning.rl.train``, then Table III over seeds.

    python -m apr_learning.experiment --song stan --songs-dir DIR --methods apr pianomime task \\
        --seeds 3 --preset cpu --reference ref.npz --out results/stan_cpu [--jobs 2]

Every run trains in its own folder ``OUT/runs/SONG/METHOD/seedS`` (a normal ``apr_learning.rl.train``
run folder, log in ``train.log``). Re-running the same command skips finished runs (their
``policy.pt`` exists), resumes interrupted ones from their newest checkpoint and starts the rest,
so the grid survives Ctrl-C, ``kill -9`` and a reboot. Ctrl-C / SIGTERM stop the running trainings
cleanly (each checkpoints its last completed iteration).

With ``--ray [ADDRESS]`` each run is a Ray task instead (``apr_learning.ray_grid``): same command,
same run folders, retried and resumed when its node dies; a local Ray, or a cluster to join.

Then each finished run's best-F1 checkpoint is exported (``policy_best.pt``) and evaluated
deterministically (``apr_learning.eval.evaluate``; scores cached in ``eval_best.json``), and per song
``OUT/SONG/`` gets ``table.csv`` / ``table.md`` (mean ± std over seeds, Δ % of the means vs
PianoMime, the IK prior as a row) and ``learning_curves.png`` (F1, cPSI, BSE, FAC per iteration,
mean ± std band), and the lowest seed's PianoMime | APR evaluation episodes as a close-up
side-by-side video of one hand with stills at matched steps (``posture_side_by_side.mp4``,
``stills/``). ``OUT/table.md`` joins all songs.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Final

from apr_hand.atomic_file import atomic_write

from apr_learning.eval.tables import MethodResult
from apr_learning.methods import method_label, method_names, method_with_role
from apr_learning.rl.config import DEVICES, ENV_BACKENDS, PRESETS, recorded_batch_size
from apr_learning.rl.train_cli import import_flagged_methods, parse_set
from apr_learning.run_spec import ExperimentError, GridConfig, RunSpec, grid, run_status, slug, train_command

SEED_CURVE_TAGS: Final[tuple[str, ...]] = (
    "charts/f1_eval",
    "charts/cpsi_eval",
    "charts/bse_eval",
    "charts/fac_eval",
)
EVAL_FILE: Final[str] = "eval_best.json"
BEST_POLICY: Final[str] = "policy_best.pt"


def run_grid(specs: Sequence[RunSpec], config: GridConfig, out: Path, jobs: int = 1) -> list[RunSpec]:
    """Train every unfinished run, ``jobs`` at a time, each as its own process; returns the runs that
    failed. SIGINT/SIGTERM are passed on to the trainings (they checkpoint) and end the grid."""
    todo = [s for s in specs if run_status(s.run_dir(out)) != "done"]
    for s in specs:
        if s not in todo:
            print(f"[experiment] done already: {s.run_dir(out)}")
    running: dict[RunSpec, subprocess.Popen] = {}
    failed: list[RunSpec] = []
    stop = {"signal": None}

    def _on_signal(signum, _frame):
        stop["signal"] = signum
        for p in running.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        while (todo or running) and stop["signal"] is None:
            while todo and len(running) < max(1, jobs) and stop["signal"] is None:
                spec = todo.pop(0)
                run_dir = spec.run_dir(out)
                run_dir.mkdir(parents=True, exist_ok=True)
                cmd = train_command(spec, config, run_dir)
                verb = "resuming" if "--resume" in cmd else "starting"
                print(
                    f"[experiment] {verb} {spec.song}/{spec.method}/seed{spec.seed} -> {run_dir}", flush=True
                )
                log = open(run_dir / "train.log", "ab")  # noqa: SIM115 - closed with the process
                running[spec] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
                log.close()
            time.sleep(0.5)
            for spec, proc in list(running.items()):
                if proc.poll() is None:
                    continue
                del running[spec]
                if proc.returncode == 0 and run_status(spec.run_dir(out)) == "done":
                    print(f"[experiment] finished {spec.song}/{spec.method}/seed{spec.seed}", flush=True)
                elif stop["signal"] is None:
                    failed.append(spec)
                    print(
                        f"[experiment] FAILED {spec.song}/{spec.method}/seed{spec.seed} "
                        f"(exit {proc.returncode}); see {spec.run_dir(out) / 'train.log'}",
                        flush=True,
                    )
        deadline = time.monotonic() + 120.0  # interrupted: let the trainings write their checkpoint
        for proc in running.values():
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    if stop["signal"] is not None:
        raise KeyboardInterrupt
    return failed


def _score_episode(
    song: str, songs_dir: str | None, env_metadata: dict, method, out_dir: Path, slug: str,
    max_steps: int | None,
) -> MethodResult:  # fmt: skip
    """One deterministic episode of ``method`` (an ``evaluate.Method``) on ``song`` under the env
    config of a policy's ``env_metadata``, the rollout kept in ``out_dir/rollouts/slug.npz``."""
    from apr_learning.eval.evaluate import EnvCache, _evaluate_one

    envs = EnvCache()
    try:
        env = envs.get(song, songs_dir, env_metadata)
        result, _, _ = _evaluate_one(
            env, method, out_dir, slug, seed=0, max_steps=max_steps, video=False, audio=False
        )
    finally:
        envs.close()
    result.song = song
    return result


def _write_json(path: Path, doc: dict) -> None:
    """``doc`` to ``path`` through a tmp file and a rename (a killed grid leaves no torn cache)."""
    text = json.dumps(doc, indent=2, default=float)
    atomic_write(path, lambda tmp: tmp.write_text(text))


def evaluate_run(spec: RunSpec, out: Path, songs_dir: str | None, max_steps: int | None) -> MethodResult:
    """Export the run's best checkpoint and score it deterministically (cached in eval_best.json)."""
    from apr_learning.eval.evaluate import load_method
    from apr_learning.rl.export import export_run

    run_dir = spec.run_dir(out)
    cache = run_dir / EVAL_FILE
    best = run_dir / "checkpoints" / "best.pt"
    if cache.is_file() and (not best.is_file() or cache.stat().st_mtime >= best.stat().st_mtime):
        doc = json.loads(cache.read_text())
        return MethodResult(spec.song, spec.method, doc["scores"], checkpoint=doc.get("checkpoint", ""))
    policy = export_run(run_dir, "best", run_dir / BEST_POLICY)
    method = load_method(policy)
    result = _score_episode(
        spec.song, songs_dir, method.metadata, method, run_dir / "eval", "best", max_steps
    )
    _write_json(cache, {"scores": result.scores, "checkpoint": str(policy)})
    return result


def evaluate_prior(
    song: str, out: Path, songs_dir: str | None, metadata: dict, max_steps: int | None
) -> MethodResult:
    """The IK prior alone under the runs' env config (cached in OUT/SONG/ik_prior.json)."""
    from apr_learning.eval.evaluate import ik_prior_method

    song_dir = out / slug(song)
    cache = song_dir / "ik_prior.json"
    if cache.is_file():
        return MethodResult(song, "ik_prior", json.loads(cache.read_text())["scores"])
    result = _score_episode(song, songs_dir, metadata, ik_prior_method(), song_dir, "ik_prior", max_steps)
    _write_json(cache, {"scores": result.scores})
    return result


def run_curves(run_dir: Path) -> dict:
    """A run's eval curves, TensorBoard steps converted to training iterations."""
    import yaml

    from apr_learning.eval.tb_reader import read_scalars

    batch = recorded_batch_size(yaml.safe_load((run_dir / "config.yaml").read_text()) or {}) or 1
    return {t: (s / batch, v) for t, (s, v) in read_scalars(run_dir, SEED_CURVE_TAGS).items()}


def posture_pictures(runs: Sequence[RunSpec], out: Path, song_dir: Path, song: str) -> list[Path]:
    """PianoMime | APR close-ups of the lowest seed of each (its best checkpoint's evaluation episode):
    ``posture_side_by_side.mp4`` and ``stills/posture_stepNNNN.png`` at matched busy steps."""
    from apr_sim.env.config import env_config_from_dict
    from apr_sim.media.posture_video import busy_steps, side_by_side, write_stills
    from apr_sim.world.env_model import env_model

    from apr_learning.eval.evaluate import policy_metadata
    from apr_learning.eval.rollout import load_rollout

    baseline, ours = method_with_role("baseline"), method_with_role("ours")
    picked = {}
    for method in (baseline, ours):
        cands = sorted((s for s in runs if s.method == method), key=lambda s: s.seed)
        npz = cands[0].run_dir(out) / "eval" / "rollouts" / "best.npz" if cands else None
        if npz is None or not npz.is_file():
            return []
        picked[method] = (cands[0], load_rollout(npz))
    meta = policy_metadata(picked[ours][0].run_dir(out) / BEST_POLICY)
    model = env_model(env_config_from_dict(meta.get("env_config")).physics)
    qpos = {method_label(m): r.qpos for m, (_, r) in picked.items()}
    if any(q is None for q in qpos.values()):
        return []
    video, frames = side_by_side(model, qpos, song_dir / "posture_side_by_side.mp4")
    rollout = picked[baseline][1]
    steps = busy_steps(rollout.key_activation, 4) if rollout.key_activation is not None else [0]
    title = f"{song}: seed {picked[ours][0].seed}, best checkpoints"
    return [video, *write_stills(frames, steps, song_dir / "stills", rollout.control_dt, title)]


def summarize(
    specs: Sequence[RunSpec],
    out: Path,
    songs_dir: str | None,
    max_steps: int | None,
    note: str = "",
    video: bool = True,
) -> dict:
    """Tables, curves (and posture pictures) of every finished run; returns {song: markdown}."""
    from apr_learning.eval.evaluate import policy_metadata
    from apr_learning.eval.plots import plot_seed_curves
    from apr_learning.eval.seed_tables import seed_markdown, write_seed_csv

    done = [s for s in specs if run_status(s.run_dir(out)) == "done"]
    tables: dict[str, str] = {}
    all_results: list[MethodResult] = []
    for song in dict.fromkeys(s.song for s in specs):
        runs = [s for s in done if s.song == song]
        if not runs:
            continue
        results = [evaluate_run(s, out, songs_dir, max_steps) for s in runs]
        meta = policy_metadata(runs[0].run_dir(out) / "policy.pt")
        results.insert(0, evaluate_prior(song, out, songs_dir, meta, max_steps))
        song_dir = out / slug(song)
        write_seed_csv(song_dir / "table.csv", results)
        tables[song] = seed_markdown(results, title=f"{song}: Table III over seeds", note=note)
        (song_dir / "table.md").write_text(tables[song])
        curves: dict[str, list[dict]] = {}
        for s in runs:
            curves.setdefault(method_label(s.method), []).append(run_curves(s.run_dir(out)))
        plot_seed_curves(curves, song_dir / "learning_curves.png", title=f"{song} (mean ± std over seeds)")
        if video:
            posture_pictures(runs, out, song_dir, song)
        all_results += results
    if all_results:
        (out / "table.md").write_text(seed_markdown(all_results, title="Table III over seeds", note=note))
    return tables


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The grid's command line (``--import`` first, so methods of your own are choices)."""
    import_flagged_methods(argv)
    ap = argparse.ArgumentParser(
        prog="python -m apr_learning.experiment", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--song", action="append", required=True, help="song name or MIDI path (repeatable)")
    ap.add_argument("--songs-dir", default=None, help="extra songs folder (e.g. PianoMime's)")
    paper_pair = [m for m in (method_with_role("ours"), method_with_role("baseline")) if m]
    ap.add_argument("--methods", nargs="+", default=paper_pair, choices=method_names(),
                    help=f"methods to train (default: {' '.join(paper_pair)})")  # fmt: skip
    ap.add_argument("--import", dest="imports", action="append", default=[], metavar="MODULE",
                    help="import a module or .py file that registers a method (repeatable)")  # fmt: skip
    ap.add_argument("--seeds", type=int, default=3, help="seeds 1..N per (song, method)")
    ap.add_argument("--preset", choices=tuple(PRESETS), default="cpu", help="TrainConfig preset of new runs")
    ap.add_argument("--reference", default=None, help="APR reference transitions (needed for apr)")
    ap.add_argument("--out", type=Path, required=True, help="grid folder (runs/, per-song tables)")
    ap.add_argument("--jobs", type=int, default=1, help="runs trained at the same time (default 1)")
    ap.add_argument("--iterations", type=int, default=None, help="ppo.num_iterations of new runs")
    ap.add_argument("--num-envs", type=int, default=None, help="ppo.num_envs of new runs")
    ap.add_argument("--num-workers", type=int, default=None, help="run.num_workers: env processes per run")
    ap.add_argument("--device", choices=DEVICES, default=None, help="run.device of new runs")
    ap.add_argument("--env-backend", choices=ENV_BACKENDS, default=None,
                    help="run.env_backend of new runs: processes (shm, default), Ray actors (ray) or "
                         "MuJoCo Warp worlds batched on --device (warp)")  # fmt: skip
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="TrainConfig key of new runs (repeatable; keys: train -h; a method's own keys, "
                         "e.g. apr.w_style, reach its runs only)")  # fmt: skip
    ap.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                    help="run each training as a Ray task: no ADDRESS starts a local Ray, 'auto' joins "
                    "the cluster of this machine, HOST:PORT joins that one (docs/training.md)")  # fmt: skip
    ap.add_argument("--ray-retries", type=int, default=3,
                    help="with --ray: retries of a run whose node or trainer died (it resumes)")  # fmt: skip
    ap.add_argument("--eval-only", action="store_true", help="no training: tables of the finished runs")
    ap.add_argument("--eval-max-steps", type=int, default=None, help="cap evaluation episodes (tests)")
    ap.add_argument("--note", default="", help="a line printed under each table (budget, data)")
    ap.add_argument("--no-video", action="store_true", help="skip the PianoMime | APR posture video/stills")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error("--seeds must be >= 1")
    if args.reference and not Path(args.reference).is_file():
        ap.error(f"--reference {args.reference} not found: build it with python -m apr_learning.dataset")
    return args


FLAG_KEYS = {"iterations": "ppo.num_iterations", "num_envs": "ppo.num_envs", "num_workers": "run.num_workers",
             "device": "run.device", "env_backend": "run.env_backend"}  # fmt: skip
"""The grid's flags -> the TrainConfig keys they set on new runs."""


def grid_config(args: argparse.Namespace) -> GridConfig:
    """The typed settings every new run of the grid shares, from its command line."""
    flags = {key: getattr(args, flag) for flag, key in FLAG_KEYS.items() if getattr(args, flag) is not None}
    values = flags | parse_set(args.set)
    if args.imports:
        values["imports"] = list(args.imports)
    return GridConfig(args.preset, args.songs_dir, args.reference, values)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    specs = grid(args.song, args.methods, range(1, args.seeds + 1))
    config = grid_config(args)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    if not args.eval_only:
        try:
            config.check(specs)  # every method's config, before any run starts
            if args.ray is not None:
                from apr_learning.ray_grid import run_grid_ray

                failed = run_grid_ray(specs, config, out, args.ray, retries=args.ray_retries)
            else:
                failed = run_grid(specs, config, out, jobs=args.jobs)
        except ExperimentError as exc:
            print(f"[experiment] error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print("[experiment] interrupted: re-run the same command to resume", file=sys.stderr)
            return 130
        if failed:
            print(f"[experiment] {len(failed)} run(s) failed; fix and re-run to resume them", file=sys.stderr)
    tables = summarize(
        specs, out, args.songs_dir, args.eval_max_steps, note=args.note, video=not args.no_video
    )
    for md in tables.values():
        print(md)
    missing = [s for s in specs if run_status(s.run_dir(out)) != "done"]
    if missing:
        print(f"[experiment] {len(missing)} run(s) unfinished: re-run to resume", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
