"""The workspace builds with colcon like a stock ROS 2 Jazzy install (``ros2 run <pkg> <exe>``
layout + ament index), and every node is a venv console script and a ``python -m`` module."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PY_PACKAGES = ("apr_hand", "apr_capture", "apr_retarget", "apr_sim", "apr_learning")
BRINGUP = "apr_bringup"  # launch + YAML files only (no console scripts, not installed in the venv)
VENV = Path(sys.prefix)


def console_scripts(pkg: str) -> dict[str, str]:
    """Executable name -> module, from the package's setup.py console_scripts."""
    text = (REPO / "src" / pkg / "setup.py").read_text()
    return dict(re.findall(r'"\s*(\w+)\s*=\s*([\w.]+):\w+\s*"', text))


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory) -> Path:
    """colcon build of the ament_python packages into a temp install space.

    apr_msgs is built into the venv by scripts/install.sh (the same ament_cmake build) and found
    through AMENT_PREFIX_PATH as an underlay (so it is left out of --base-paths); building it into
    this overlay as well is what ros-on-pip.md point 4 warns against.
    """
    tmp = tmp_path_factory.mktemp("colcon")
    env = {**os.environ, "AMENT_PREFIX_PATH": os.environ.get("AMENT_PREFIX_PATH", str(VENV))}
    env["PATH"] = f"{VENV / 'bin'}:{env['PATH']}"
    cmd = [str(VENV / "bin" / "colcon"), "--log-base", str(tmp / "log"), "build", "--base-paths"]
    cmd += [f"src/{pkg}" for pkg in (*PY_PACKAGES, BRINGUP)]
    cmd += ["--build-base", str(tmp / "build"), "--install-base", str(tmp / "install")]
    cmd += ["--event-handlers", "console_direct-"]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return tmp / "install"


def test_colcon_layout(colcon_install):
    for pkg in PY_PACKAGES:
        share = colcon_install / pkg / "share"
        assert (share / "ament_index" / "resource_index" / "packages" / pkg).is_file(), pkg
        assert (share / pkg / "package.xml").is_file()
        for exe in console_scripts(pkg):
            path = colcon_install / pkg / "lib" / pkg / exe
            assert path.is_file() and os.access(path, os.X_OK), f"missing {path} (ros2 run {pkg} {exe})"
    # What `ros2 launch apr_bringup <file>` finds: launch files and their parameter files in share/.
    share = colcon_install / BRINGUP / "share" / BRINGUP
    assert (
        colcon_install / BRINGUP / "share" / "ament_index" / "resource_index" / "packages" / BRINGUP
    ).is_file()
    launch = ("capture", "sim", "mirror")
    for rel in [f"launch/{n}.launch.py" for n in launch] + [f"config/{n}.yaml" for n in launch]:
        assert (share / rel).is_file(), f"{share / rel} not installed (setup.py data_files)"
    web = list((colcon_install / "apr_capture").rglob("apr_capture/web/hands.js"))
    assert web, "the WebXR page is not installed as package data"
    # What `ros2 run apr_capture quest_bridge --help` executes, importing the overlay's copy.
    site = web[0].parents[2]
    exe = colcon_install / "apr_capture" / "lib" / "apr_capture" / "quest_bridge"
    env = {**os.environ, "PYTHONPATH": f"{site}:{os.environ.get('PYTHONPATH', '')}"}
    proc = subprocess.run([str(exe), "--help"], capture_output=True, text=True, env=env, timeout=60)
    assert proc.returncode == 0 and "--bind-address" in proc.stdout, proc.stderr


def test_apr_msgs_in_underlay():
    """apr_msgs (ament_cmake) is installed in the venv prefix with its ament index entry."""
    assert (VENV / "share" / "ament_index" / "resource_index" / "packages" / "apr_msgs").is_file()
    assert (VENV / "share" / "apr_msgs" / "msg" / "HandSkeleton.msg").is_file()
    from apr_msgs.msg import HandSkeleton

    assert len(HandSkeleton().poses) == HandSkeleton.NUM_JOINTS == 26


def test_console_scripts_and_modules():
    procs = {}
    for pkg in PY_PACKAGES:
        for exe, module in console_scripts(pkg).items():
            assert (VENV / "bin" / exe).is_file(), f"{exe} is not a console script in the venv"
            procs[module] = subprocess.Popen(
                [sys.executable, "-m", module, "--help"],
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
    assert "apr_capture.quest_bridge" in procs
    failures = []
    for module, proc in procs.items():
        try:
            out, _ = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
            failures.append(f"python -m {module} --help did not exit in 30 s (does it parse --help?)")
            continue
        if proc.returncode != 0 or "usage" not in out.lower():
            failures.append(f"python -m {module} --help failed:\n{out[-1500:]}")
    assert not failures, "\n".join(failures)
