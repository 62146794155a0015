"""MuJoCo's passive interactive viewer for piano_sim (``--viewer``), with a display check first."""

from __future__ import annotations

import os
import subprocess
import sys
from typing import Any

NO_DISPLAY_FIX = (
    "run piano_sim in a desktop session (or over `ssh -X`, or under `xvfb-run -a piano_sim --viewer ...` "
    "to test without a screen), or film the run offscreen with --record-video OUT.mp4 instead"
)


class ViewerUnavailableError(RuntimeError):
    """No display to open the viewer on (the message names what is missing and the fix)."""


def display_problem(env: dict[str, str] | None = None) -> str | None:
    """Why the interactive viewer cannot open here, or None when a display answers.

    Checks ``DISPLAY`` / ``WAYLAND_DISPLAY`` first, then initialises GLFW in a child process:
    MuJoCo's viewer initialises GLFW on its own thread and would wait forever if that failed.
    """
    env = dict(os.environ if env is None else env)
    if sys.platform.startswith("linux") and not env.get("DISPLAY") and not env.get("WAYLAND_DISPLAY"):
        return f"--viewer needs a display, but neither DISPLAY nor WAYLAND_DISPLAY is set: {NO_DISPLAY_FIX}"
    probe = (
        "import sys, glfw\n"
        "errors = []\n"
        "glfw.set_error_callback(lambda code, text: errors.append(text.decode(errors='replace')))\n"
        "ok = glfw.init()\n"
        "glfw.terminate()\n"
        "sys.exit(0 if ok else (errors or ['glfw.init() failed'])[-1])\n"
    )
    try:
        res = subprocess.run(
            [sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=30
        )
    except subprocess.TimeoutExpired:
        shown = env.get("DISPLAY", "")
        return f"--viewer: initialising GLFW on display {shown!r} hung for 30 s: {NO_DISPLAY_FIX}"
    if res.returncode != 0:
        why = (res.stderr.strip().splitlines() or [f"exit code {res.returncode}"])[-1]
        shown = env.get("DISPLAY") or env.get("WAYLAND_DISPLAY")
        return f"--viewer: cannot open the display {shown!r} (GLFW: {why}): {NO_DISPLAY_FIX}"
    return None


class PassiveViewer:
    """``mujoco.viewer.launch_passive`` on the env's model/data; ``sync()`` after every control step."""

    def __init__(self, model: Any, data: Any) -> None:
        problem = display_problem()  # never let launch_passive wait forever on a dead display
        if problem is not None:
            raise ViewerUnavailableError(problem)
        import threading

        import mujoco.viewer

        before = set(threading.enumerate())
        self.handle = mujoco.viewer.launch_passive(model, data)
        # The viewer renders on a daemon thread of its own: keep it, to join it on close.
        self._threads = [t for t in threading.enumerate() if t not in before]

    def running(self) -> bool:
        """False once the user closed the window."""
        return bool(self.handle.is_running())

    def sync(self) -> None:
        """Show the current state (and pick up the user's perturbations)."""
        self.handle.sync()

    def close(self, timeout_s: float = 5.0) -> None:
        """Close the window and join the viewer's render thread (bounded): a process that exits
        while that daemon thread still tears down its GL window crashes (seen under Xvfb)."""
        self.handle.close()
        for thread in self._threads:
            thread.join(timeout_s)
