"""Test helper: start a group of node processes that outlives one test (a module fixture)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager


@contextmanager
def spawn_group(stop_timeout: float = 10.0) -> Iterator[Callable[..., subprocess.Popen]]:
    """Like conftest's ``spawn`` fixture: every process started through it is stopped on exit
    (SIGINT, then SIGKILL after ``stop_timeout`` s), also when the body raised."""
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
