"""A child process whose output lines a thread collects, for the demo and the capture benchmarks."""

from __future__ import annotations

import signal
import subprocess
import threading
import time

from .errors import RecorderError


class ChildProcess:
    """Runs ``cmd`` (stdout and stderr merged), collecting its lines in ``lines`` (echoed when
    ``verbose``). ``new_session`` puts it in a process group of its own. ``stop`` ends exactly this
    pid: SIGINT, then SIGKILL after ``timeout``."""

    def __init__(self, cmd: list[str], verbose: bool = False, new_session: bool = False) -> None:
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=new_session
        )
        self.pid = self.proc.pid
        self.lines: list[str] = []
        self.verbose = verbose
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())
            if self.verbose:
                print("  | " + line.rstrip(), flush=True)

    def wait_for(self, needles: str | list[str], timeout: float = 30.0) -> None:
        """Until every needle has appeared in some output line; RecorderError with the last lines
        when the process exits first or ``timeout`` s pass."""
        needles = [needles] if isinstance(needles, str) else needles
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(any(n in ln for ln in self.lines) for n in needles):
                return
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise RecorderError(f"{self.proc.args[2]} did not report {needles}:\n" + "\n".join(self.lines[-20:]))

    def stop(self, timeout: float = 15.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()
