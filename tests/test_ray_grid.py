"""The experiment grid on a real two-node Ray cluster: a worker node dies mid-run, the grid finishes,
the killed run resumes from its checkpoint, and the table equals the local mode's."""

from __future__ import annotations

import csv
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from apr_learning.run_spec import grid, run_status
from ray_cluster import CLUSTER_ENV, LocalRayCluster, ray_test_env

pytest.importorskip("ray")

SONG = "twinkle_two_hands"
METHODS = ["task", "pianomime"]
_ATTEMPT = re.compile(r"^\[ray\] node (\w+) raylet (\d+) trainer (\d+) resume_from (\w+): (.*)$", re.M)


def _cmd(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "apr_learning.experiment", "--song", SONG, "--methods", *METHODS,
            "--seeds", "1", "--preset", "smoke", "--iterations", "6", "--num-workers", "1",
            "--eval-max-steps", "32", "--no-video", "--out", str(out), *extra]  # fmt: skip


def _attempts(run_dir: Path) -> list[tuple[str, int, int, str, str]]:
    log = run_dir / "train.log"
    text = log.read_text(errors="replace") if log.is_file() else ""
    return [(n, int(r), int(t), k, c) for n, r, t, k, c in _ATTEMPT.findall(text)]


def _wait_stopped(pid: int, timeout: float = 10.0) -> None:
    """Until ``/proc/PID/stat`` shows the process stopped (state T), bounded in time."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        stat = Path(f"/proc/{pid}/stat").read_text()
        if stat[stat.rindex(")") + 2] in "Tt":
            return
        time.sleep(0.01)
    raise AssertionError(f"process {pid} did not stop within {timeout} s")


def _iterations(run_dir: Path) -> list[int]:
    return sorted(int(p.stem.split("_")[1]) for p in (run_dir / "checkpoints").glob("iter_*.pt"))


def _table(out: Path) -> list[dict]:
    return list(csv.DictReader(open(out / SONG / "table.csv")))


@pytest.mark.slow
def test_grid_on_two_node_cluster_survives_a_dead_node_and_matches_local_mode(tmp_path):
    ray_out, local_out = tmp_path / "ray_grid", tmp_path / "local_grid"
    specs = grid([SONG], METHODS, [1])
    cluster = LocalRayCluster(num_cpus=1)
    grid_proc = None
    try:
        cluster.head()
        worker = cluster.add_worker()
        worker_raylet = worker.raylet_pids()[0]
        grid_proc = subprocess.Popen(_cmd(ray_out, "--ray", cluster.address), stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, start_new_session=True,
                                     env={**os.environ, **CLUSTER_ENV})  # fmt: skip
        # Wait for the run on the worker node to have checkpoints, then freeze its trainer (so the
        # folder cannot change), copy the folder for the local comparison and kill the node's raylet.
        victim, deadline = None, time.monotonic() + 300
        while victim is None and time.monotonic() < deadline and grid_proc.poll() is None:
            for spec in specs:
                att = _attempts(spec.run_dir(ray_out))
                if att and att[0][1] == worker_raylet and len(_iterations(spec.run_dir(ray_out))) >= 1:
                    if _iterations(spec.run_dir(ray_out))[-1] >= 2:
                        victim = spec
            time.sleep(0.2)
        assert victim is not None, f"no run reached iteration 2 on the worker node: {grid_proc.poll()}"
        victim_dir = victim.run_dir(ray_out)
        trainer = _attempts(victim_dir)[0][2]
        os.kill(trainer, signal.SIGSTOP)
        _wait_stopped(trainer)  # the signal is asynchronous: read the folder only once it took effect
        frozen_at = _iterations(victim_dir)[-1]
        shutil.copytree(victim_dir, victim.run_dir(local_out))
        assert cluster.kill_raylet(worker) == worker_raylet
        # The node is dead: its trainer too, now. Left stopped, it is resumed by the kernel when its
        # Ray worker exits (the SIGCONT an orphaned, stopped process group gets) and could write one
        # more checkpoint before it dies, so the retry would resume from a later iteration than the
        # folder copied above (seen twice in CI).
        os.kill(trainer, signal.SIGKILL)
        out, _ = grid_proc.communicate(timeout=600)
        assert grid_proc.returncode == 0, out[-4000:]
        assert all(run_status(s.run_dir(ray_out)) == "done" for s in specs), out[-3000:]
        attempts = _attempts(victim_dir)
        assert len(attempts) == 2, attempts  # killed once, retried once
        first, retry = attempts
        assert first[3] == "none" and "--resume" not in first[4]
        assert retry[3] == str(frozen_at) and "--resume" in retry[4]  # resumed, not restarted
        assert retry[1] != worker_raylet  # on the surviving node
        with pytest.raises(ProcessLookupError):
            os.kill(trainer, 0)  # the killed node's trainer died with it
    finally:
        if grid_proc is not None and grid_proc.poll() is None:
            os.killpg(grid_proc.pid, signal.SIGKILL)
            grid_proc.wait(timeout=30)
        cluster.stop()
    # The local mode from the same state (the killed run resumed from the same checkpoint).
    res = subprocess.run(_cmd(local_out), capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert f"resuming {SONG}/{victim.method}/seed1" in res.stdout
    assert _table(ray_out) == _table(local_out)
    assert (ray_out / SONG / "table.md").read_text() == (local_out / SONG / "table.md").read_text()


def test_run_resources_and_workers():
    from apr_learning.ray_grid import resolve_workers, run_resources
    from apr_learning.run_spec import GridConfig, RunSpec

    spec = RunSpec("twinkle", "task", 1)
    paper = GridConfig("paper", values={"run.device": "cuda"})
    assert resolve_workers(paper.config_for(spec), largest_node_cpus=16) == 16  # "all cores", capped
    assert resolve_workers(GridConfig("cpu").config_for(spec), 16) == 1  # the preset's
    assert resolve_workers(paper.with_values(num_workers=3).config_for(spec), 16) == 3  # an old flat key too
    workers8 = paper.with_values(**{"run.num_workers": 8})
    assert run_resources(workers8.config_for(spec)) == {"num_cpus": 8.0, "num_gpus": 1.0}
    ray_envs = workers8.with_values(**{"run.env_backend": "ray", "run.device": "cpu"})
    assert run_resources(ray_envs.config_for(spec)) == {"num_cpus": 1.0, "num_gpus": 0.0}  # its actors ask


@pytest.mark.timeout(1800)  # two Ray start-ups and a training run: a hang bound for a slow, busy machine
def test_local_ray_without_address_trains_and_refuses_an_impossible_request(tmp_path):
    """``--ray`` alone starts a Ray on this machine (loopback only, its own temp dir)."""
    ray_tmp = tempfile.mkdtemp(prefix="rt", dir="/tmp")
    ray_test_env()
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_TMPDIR": ray_tmp}
    try:
        out = tmp_path / "grid"
        cmd = [sys.executable, "-m", "apr_learning.experiment", "--song", SONG, "--methods", "task",
               "--seeds", "1", "--preset", "smoke", "--iterations", "1", "--eval-max-steps", "16",
               "--no-video", "--out", str(out), "--ray"]  # fmt: skip
        # 64 env workers for 64 envs: more CPUs than this machine's node (a run uses at most one per env)
        bad = subprocess.run(
            [*cmd, "--num-workers", "64", "--num-envs", "64"],
            capture_output=True,
            text=True,
            timeout=600,
            env=env,
        )
        assert bad.returncode == 2 and "asks for 64 CPUs" in bad.stderr and "--num-workers" in bad.stderr
        res = subprocess.run(
            [*cmd, "--num-workers", "1"], capture_output=True, text=True, timeout=1200, env=env
        )
        assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
        said = res.stdout[-3000:] + res.stderr[-3000:]
        assert "[experiment] ray: 1 run(s) on 1 node(s), each 1 CPU(s)" in res.stdout, said
        run_dir = grid([SONG], ["task"], [1])[0].run_dir(out)
        assert run_status(run_dir) == "done" and len(_attempts(run_dir)) == 1, (_attempts(run_dir), said)
        assert {r["method"] for r in _table(out)} == {"ik_prior", "task"}, said
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)
