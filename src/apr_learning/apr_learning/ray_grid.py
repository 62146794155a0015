"""The experiment grid on Ray: each run one Ray task that runs the local mode's train command.

A task asks for the CPUs of its env workers (``--num-workers``; 1 with ``--env-backend ray``,
whose actors ask for their own) and a GPU with ``--device cuda``. It computes the run's command
when it starts, on whichever node Ray picked, exactly as the local mode does (``--resume`` when
the run folder holds checkpoints), and trains in the same run folder: the folders must be on
storage every node sees at the same path. A task whose node or trainer dies (a killed raylet, an
OOM kill, a lost machine) is retried by Ray up to ``--ray-retries`` times and resumes from the
run's newest checkpoint; a trainer that exits with an error is not retried (it would fail again).
The trainer is killed with the Ray worker that started it, so a retry never meets a stale trainer
on the same node.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

from apr_learning.rl.config import TrainConfig
from apr_learning.run_spec import ExperimentError, GridConfig, RunSpec, run_status, train_command

THREAD_VARS: Final[tuple[str, ...]] = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
RAY_LOG_PREFIX: Final[str] = "[ray]"

# Started with the trainer's argv: dies with its parent (the Ray worker), then becomes the trainer.
_DIE_WITH_PARENT = (
    "import ctypes, os, signal, sys\n"
    "ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG\n"
    "if os.getppid() != int(sys.argv[1]):\n"
    "    sys.exit(137)\n"
    "os.execv(sys.argv[2], sys.argv[2:])\n"
)


class RunKilled(RuntimeError):
    """The trainer died of a signal (its node or Ray worker went away): Ray retries the task."""


def _import_ray():
    try:
        import ray  # noqa: PLC0415 - optional dependency
    except ImportError as exc:
        raise ExperimentError(
            "--ray needs the ray package: pip install -e 'src/apr_learning[ray]' (make install does)"
        ) from exc
    return ray


def run_resources(cfg: TrainConfig) -> dict[str, float]:
    """The Ray resources of one run: its env workers' CPUs (1 with the ray env backend, whose actors
    ask for their own) and a GPU with ``run.device`` cuda."""
    cpus = 1 if cfg.run.env_backend == "ray" else max(1, cfg.run.num_workers)
    return {"num_cpus": float(cpus), "num_gpus": 1.0 if cfg.run.device == "cuda" else 0.0}


def resolve_workers(cfg: TrainConfig, largest_node_cpus: int) -> int:
    """Env workers per run: ``run.num_workers`` if set (flag, --set or the preset), else (the
    default, "all cores") the run's envs capped by the largest node's CPUs."""
    if cfg.run.num_workers > 0:
        return min(cfg.run.num_workers, cfg.ppo.num_envs)
    return max(1, min(cfg.ppo.num_envs, largest_node_cpus))


def train_task(spec: RunSpec, grid: GridConfig, out: str, cwd: str, env: dict[str, str | None]) -> dict:
    """One run on a Ray node: the local mode's command, in the same run folder (appending to
    ``train.log``); raises ``RunKilled`` when the trainer dies of a signal, so Ray retries."""
    import ray

    run_dir = spec.run_dir(Path(out))
    run_dir.mkdir(parents=True, exist_ok=True)
    resume_from = _newest_iteration(run_dir) if run_status(run_dir) == "partial" else None
    cmd = train_command(spec, grid, run_dir)
    child_env = dict(os.environ)
    for k, v in env.items():
        if v is None:
            child_env.pop(k, None)
        else:
            child_env[k] = v
    ctx = ray.get_runtime_context()
    child_env["RAY_ADDRESS"] = ctx.gcs_address  # the ray env backend joins this cluster
    with open(run_dir / "train.log", "ab") as log:
        proc = subprocess.Popen(
            [sys.executable, "-c", _DIE_WITH_PARENT, str(os.getpid()), *cmd],
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=cwd if os.path.isdir(cwd) else None,
            env=child_env,
        )
        node = ctx.get_node_id()
        line = (
            f"{RAY_LOG_PREFIX} node {node} raylet {os.getppid()} trainer {proc.pid} "
            f"resume_from {resume_from if resume_from is not None else 'none'}: {' '.join(cmd)}\n"
        )
        log.write(line.encode())
        log.flush()
        try:
            rc = proc.wait()
        except KeyboardInterrupt:  # ray.cancel: let the trainer checkpoint its last iteration
            proc.send_signal(signal.SIGINT)
            try:
                rc = proc.wait(timeout=120)
            except subprocess.TimeoutExpired:
                proc.kill()
                rc = proc.wait()
            raise
    if rc < 0:
        raise RunKilled(f"trainer of {run_dir} died of signal {-rc}")
    return {"returncode": rc, "status": run_status(run_dir), "node": node, "resume_from": resume_from}


def _newest_iteration(run_dir: Path) -> int | None:
    """The iteration of the newest numbered checkpoint (iter_<k>.pt), None when there is none."""
    its = []
    for p in (run_dir / "checkpoints").glob("iter_*.pt"):
        try:
            its.append(int(p.stem.split("_", 1)[1]))
        except ValueError:
            continue
    return max(its) if its else None


def _connect(ray, address: str | None) -> None:
    if ray.is_initialized():
        return
    if address in (None, "", "local"):
        ray.init(include_dashboard=False, log_to_driver=False, _node_ip_address="127.0.0.1")  # one machine
    else:
        ray.init(address=address, log_to_driver=False)


def run_grid_ray(
    specs: Sequence[RunSpec], grid: GridConfig, out: Path, address: str | None, retries: int = 3
) -> list[RunSpec]:
    """Train every unfinished run as a Ray task; returns the runs that failed (as ``run_grid``)."""
    ray = _import_ray()
    todo = [s for s in specs if run_status(s.run_dir(out)) != "done"]
    for s in specs:
        if s not in todo:
            print(f"[experiment] done already: {s.run_dir(out)}")
    if not todo:
        return []
    _connect(ray, address)
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    largest = max((int(n["Resources"].get("CPU", 0)) for n in nodes), default=0)
    workers = resolve_workers(grid.config_for(todo[0]), largest)
    task_grid = grid.with_values(**{"run.num_workers": workers})
    res = run_resources(task_grid.config_for(todo[0]))
    if res["num_cpus"] > largest:
        raise ExperimentError(
            f"each run asks for {res['num_cpus']:.0f} CPUs (its env workers) but the largest Ray node "
            f"has {largest}: pass --num-workers {max(1, largest)} or add bigger nodes"
        )
    if res["num_gpus"] and not any(n["Resources"].get("GPU", 0) >= 1 for n in nodes):
        raise ExperimentError("--device cuda but no Ray node has a GPU: use --device cpu or add GPU nodes")
    remote = ray.remote(train_task).options(
        max_retries=retries, retry_exceptions=[RunKilled], **res
    )  # fmt: skip
    env = {k: os.environ.get(k) for k in THREAD_VARS}  # the trainer's threads as in the local mode
    out_abs, cwd = str(out.resolve()), os.getcwd()
    print(
        f"[experiment] ray: {len(todo)} run(s) on {len(nodes)} node(s), each "
        f"{res['num_cpus']:.0f} CPU(s){' + 1 GPU' if res['num_gpus'] else ''}",
        flush=True,
    )
    refs: dict[Any, RunSpec] = {}
    for spec in todo:
        verb = "resuming" if run_status(spec.run_dir(out)) == "partial" else "starting"
        print(
            f"[experiment] {verb} {spec.song}/{spec.method}/seed{spec.seed} -> {spec.run_dir(out)}",
            flush=True,
        )
        refs[remote.remote(spec, task_grid, out_abs, cwd, env)] = spec
    failed: list[RunSpec] = []
    pending = list(refs)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=1.0)
            for ref in ready:
                spec = refs[ref]
                try:
                    result = ray.get(ref)
                except (ray.exceptions.RayError, RunKilled) as exc:
                    result = {"returncode": None, "status": run_status(spec.run_dir(out)), "error": exc}
                name = f"{spec.song}/{spec.method}/seed{spec.seed}"
                if result["returncode"] == 0 and result["status"] == "done":
                    print(f"[experiment] finished {name}", flush=True)
                else:
                    failed.append(spec)
                    why = result.get("error") or f"exit {result['returncode']}"
                    print(
                        f"[experiment] FAILED {name} ({why}); see {spec.run_dir(out) / 'train.log'}",
                        flush=True,
                    )
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref)
        deadline = time.monotonic() + 130.0  # the trainers checkpoint their last iteration
        while pending and time.monotonic() < deadline:
            _, pending = ray.wait(pending, num_returns=len(pending), timeout=1.0)
        raise
    return failed
