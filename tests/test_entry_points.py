"""Every way the README and docs start the sim nodes still starts them after apr_sim's split by
concern: the console scripts, ``python -m`` under the new paths and under the old ones."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest

NODES = ("piano_sim", "policy_server")


@pytest.mark.parametrize(
    "cmd",
    [[sys.executable, "-m", f"apr_sim.{n}"] for n in NODES]
    + [[sys.executable, "-m", f"apr_sim.serve.{n}"] for n in NODES]
    + [[n] for n in NODES],
    ids=lambda cmd: " ".join(cmd[-2:]) if len(cmd) > 1 else cmd[0],
)
def test_node_starts_under_every_documented_path(cmd):
    if len(cmd) == 1 and shutil.which(cmd[0]) is None:
        pytest.fail(f"console script {cmd[0]} is not installed: run `make install`")
    res = subprocess.run(cmd + ["--help"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    name = cmd[-1].rsplit(".", 1)[-1]
    assert name in res.stdout and "--namespace" in res.stdout, res.stdout
