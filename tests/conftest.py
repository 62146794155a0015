"""Shared test fixtures: an isolated ROS 2 domain per test session and node subprocess helpers."""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from ray_cluster import ray_test_env

# Ray reads its auth settings once, when first imported, and any test module may import it first
# (apr_learning.experiment, apr_sim.vec.vec_backends): set them for the whole session, before all.
ray_test_env()


REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
PIANOMIME_DIR = SHARED / "data" / "pianomime"


def _reserve_ros_domain() -> int:
    """Hold an exclusive lock on one domain id for this process's lifetime (parallel runs differ)."""
    lock_dir = Path(tempfile.gettempdir()) / "apr-ros-domain-locks"
    lock_dir.mkdir(exist_ok=True)
    for domain in range(102, 232):
        fh = open(lock_dir / f"{domain}.lock", "w")  # noqa: SIM115 - kept open: it is the lock
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.close()
            continue
        globals()["_DOMAIN_LOCK"] = fh
        return domain
    raise RuntimeError("no free ROS_DOMAIN_ID in 102..231")


# Set before any test imports rclpy: every node this session starts shares this fresh domain.
os.environ["ROS_DOMAIN_ID"] = str(_reserve_ros_domain())
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(REPO / "config" / "fastdds.xml"))
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
os.environ.setdefault("MUJOCO_GL", "egl")
# MuJoCo Warp compiles its kernels once per cache (minutes on a CPU): keep the cache in the checkout
# (build/ is ignored), so a CI run compiles once and reuses it for every Warp test.
os.environ.setdefault("WARP_CACHE_PATH", str(REPO / "build" / "warp-cache"))


@contextmanager
def spawn_group(stop_timeout: float = 10.0) -> Iterator[Callable[..., subprocess.Popen]]:
    """Start processes with the session's ROS environment; every one started through it is stopped
    on exit (SIGINT, then SIGKILL after ``stop_timeout`` s), also when the body raised. Extra
    ``Popen`` keywords pass through (e.g. ``start_new_session=True``)."""
    procs: list[subprocess.Popen] = []

    def _spawn(cmd: list[str], **kwargs) -> subprocess.Popen:
        kwargs.setdefault("stdout", subprocess.PIPE)
        kwargs.setdefault("stderr", subprocess.STDOUT)
        kwargs.setdefault("text", True)
        proc = subprocess.Popen(cmd, env={**os.environ, **kwargs.pop("env", {})}, **kwargs)
        procs.append(proc)
        return proc

    try:
        yield _spawn
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + stop_timeout
        for proc in procs:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture
def spawn() -> Iterator:
    """Start a process (a node, a client) with the session's ROS environment; stopped at teardown.

    ``spawn([sys.executable, "-m", "apr_capture.quest_bridge", ...])`` returns the Popen.
    """
    with spawn_group() as start:
        yield start


def skip_unless_ci(reason: str) -> None:
    """Skip a test whose system dependency is missing here; under CI (CI set) that is a failure."""
    if os.environ.get("CI"):
        pytest.fail(f"{reason} (CI installs it in .ci/run: a missing dependency must not pass as a skip)")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def pianomime_dir() -> Path:
    """PianoMime's public example data (Stan_1), read from ../shared; never copied into the repo."""
    if not (PIANOMIME_DIR / "Stan_1" / "Stan_1.mid").is_file():
        skip_unless_ci(f"PianoMime data not found at {PIANOMIME_DIR}")
    return PIANOMIME_DIR
