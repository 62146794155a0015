"""Checkpoints are data: a planted pickle payload never runs on --resume or export; real ones load.

The payloads are real: objects whose ``__reduce__`` would create a file when unpickled, inside a real
``torch.save`` file. Each test first shows the payload is live (a plain unpickle creates its file),
so a loader that unpickled would fail the assertion that the file never appears.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from apr_learning.rl.checkpoint import (
    CHECKPOINT_DIR,
    LATEST,
    CheckpointError,
    UnsafeCheckpointError,
    find_resume_checkpoint,
    load_checkpoint,
    load_training_checkpoint,
    save_checkpoint,
    set_rng_state,
)
from apr_learning.rl.config import make_config, save_config

SONG = "c_major_scale"  # built-in, 232 control steps
TIMEOUT = 120


class OpenPayload:
    """Unpickling this calls ``open(path, "w")``: it creates ``path``."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


class ExecPayload:
    """Unpickling this runs Python source that creates ``path``."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return (exec, (f"open({self.path!r}, 'w').close()",))


PAYLOADS = {"open": OpenPayload, "exec": ExecPayload}
GLOBAL_NAME = {"open": "io.open", "exec": "builtins.exec"}


def plant(path: Path, payload: object) -> Path:
    """A checkpoint-shaped dict that carries ``payload`` deep inside, written by torch.save."""
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {"iteration": 7, "agent": {"w": torch.zeros(3)}, "scalars": {"charts/f1": payload}}
    torch.save(state, path)
    return path


def assert_payload_is_live(tmp_path: Path, kind: str) -> None:
    """The unsafe loader this change replaced would run the payload (so the tests can fail)."""
    probe = tmp_path / f"live_{kind}"
    ckpt = plant(tmp_path / f"probe_{kind}.pt", PAYLOADS[kind](probe))
    torch.load(ckpt, weights_only=False)
    assert probe.exists(), "the payload did not run under weights_only=False: the test proves nothing"
    probe.unlink()


def smoke_run_dir(tmp_path: Path) -> Path:
    """A run folder with a real config.yaml (what --resume reads first)."""
    run = tmp_path / "run"
    save_config(make_config("smoke", song=SONG, method="task", num_workers=1), run)
    return run


def test_resume_and_export_refuse_a_planted_checkpoint(tmp_path):
    """CLI ``train --resume`` and ``rl.export`` (real subprocesses) refuse it; the file never appears."""
    from apr_learning.rl.export import export_run

    for kind in PAYLOADS:
        assert_payload_is_live(tmp_path, kind)
    run = smoke_run_dir(tmp_path)
    marker = tmp_path / "pwned"
    plant(run / CHECKPOINT_DIR / LATEST, OpenPayload(marker))
    plant(run / CHECKPOINT_DIR / "iter_000007.pt", ExecPayload(marker))
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}

    resume = [sys.executable, "-m", "apr_learning.train", "--resume", str(run), "--no-progress",
              "--num-workers", "1", "--iterations", "8"]  # fmt: skip
    out = subprocess.run(resume, capture_output=True, text=True, timeout=TIMEOUT, env=env)
    assert out.returncode != 0, out.stdout[-2000:]
    assert "refused" in out.stderr and "io.open" in out.stderr, out.stderr[-2000:]
    assert not marker.exists()
    assert not (run / "tb").exists()  # refused before the run started (no env workers, no logs)

    export = [sys.executable, "-m", "apr_learning.rl.export", str(run), "--checkpoint", "latest"]
    out = subprocess.run(export, capture_output=True, text=True, timeout=TIMEOUT, env=env)
    assert out.returncode == 2, out.stderr[-2000:]
    assert "refused" in out.stderr and "io.open" in out.stderr, out.stderr[-2000:]
    with pytest.raises(UnsafeCheckpointError, match=r"builtins\.exec"):  # the same path, in process
        export_run(run, str(run / CHECKPOINT_DIR / "iter_000007.pt"))
    assert not marker.exists()
    assert not (run / "policy.pt").exists()


@pytest.mark.parametrize("kind", sorted(PAYLOADS))
def test_loader_names_the_offending_type(tmp_path, kind):
    marker = tmp_path / "pwned"
    ckpt = plant(tmp_path / CHECKPOINT_DIR / LATEST, PAYLOADS[kind](marker))
    with pytest.raises(UnsafeCheckpointError, match=GLOBAL_NAME[kind].replace(".", r"\.")):
        load_checkpoint(ckpt)
    # a planted latest.pt stops the resume search (it is not silently skipped like a torn file)
    with pytest.raises(UnsafeCheckpointError):
        find_resume_checkpoint(tmp_path)
    assert not marker.exists()


def test_object_arrays_and_foreign_values_are_refused(tmp_path):
    """uint32 numpy arrays load (old RNG keys), no other dtype does; non-data is never saved."""
    ckpt = tmp_path / "obj.pt"
    torch.save({"iteration": 1, "x": np.array(["a", {"b": 1}], dtype=object)}, ckpt)
    with pytest.raises(UnsafeCheckpointError, match="ObjectDType"):
        load_checkpoint(ckpt)
    torch.save({"iteration": 1, "x": np.arange(4, dtype=np.uint32)}, ckpt)  # an old RNG key's type
    assert load_checkpoint(ckpt)["x"].tolist() == [0, 1, 2, 3]
    torch.save({"iteration": 1, "x": np.arange(4, dtype=np.float64)}, ckpt)
    with pytest.raises(UnsafeCheckpointError, match="Float64DType"):
        load_checkpoint(ckpt)
    torch.save({"iteration": 1, "shape": torch.Size([2, 3])}, ckpt)
    assert load_checkpoint(ckpt)["shape"] == (2, 3)
    with pytest.raises(UnsafeCheckpointError, match=r"/where is a pathlib\.\w*Path"):
        save_checkpoint(tmp_path / "run", {"iteration": 1, "where": tmp_path})
    assert not (tmp_path / "run" / CHECKPOINT_DIR).exists()
    torch.save([1, 2, 3], ckpt)
    with pytest.raises(CheckpointError, match="not a checkpoint dict"):
        load_checkpoint(ckpt)


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """A real one-iteration smoke run of the current trainer (its checkpoint is what users share)."""
    from apr_learning.rl.train import train

    run = tmp_path_factory.mktemp("real") / "run"
    cfg = make_config("smoke", song=SONG, method="task", num_iterations=1, num_workers=1, eval_every=100)
    train(cfg, run, progress=False)
    return run, cfg


def test_current_trainer_checkpoints_are_plain_and_resume(trained_run, tmp_path):
    from apr_learning.rl.export import export_run
    from apr_learning.rl.train import train

    run, cfg = trained_run
    latest = run / CHECKPOINT_DIR / LATEST
    # torch's restricted loader alone, without our numpy allow-list: the trainer writes plain data
    raw = torch.load(latest, weights_only=True)
    assert isinstance(raw["rng"]["numpy"]["key"], torch.Tensor)
    state = load_training_checkpoint(latest)
    assert state["iteration"] == 1
    # the restored numpy RNG draws what the saved one would have drawn
    set_rng_state(state["rng"])
    expected = np.random.random(4)  # noqa: NPY002 - the global generator is what is checkpointed
    set_rng_state(load_checkpoint(latest)["rng"])
    assert np.array_equal(np.random.random(4), expected)  # noqa: NPY002
    # resume (the safe loader) continues the run; export (the safe loader) writes a policy
    cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, num_iterations=2))
    train(cfg, run, resume=True, progress=False)
    assert load_training_checkpoint(latest)["iteration"] == 2
    assert export_run(run, "latest", tmp_path / "policy.pt").is_file()


def test_checkpoints_of_the_previous_release_still_load(trained_run, tmp_path):
    """Before this change the numpy RNG state was np.random.get_state()'s tuple with an ndarray key."""
    run, _ = trained_run
    state = load_checkpoint(run / CHECKPOINT_DIR / LATEST)
    np.random.seed(3)  # noqa: NPY002
    state["rng"]["numpy"] = np.random.get_state()  # noqa: NPY002 - the old format
    expected = np.random.random(3)  # noqa: NPY002
    old = tmp_path / "old.pt"
    torch.save(state, old)
    with pytest.raises(Exception, match="numpy"):
        torch.load(old, weights_only=True)  # what needs the explicit numpy allow-list
    back = load_training_checkpoint(old)
    set_rng_state(back["rng"])
    assert np.array_equal(np.random.random(3), expected)  # noqa: NPY002


def test_truncated_and_mutated_checkpoints_are_clear_errors(trained_run, tmp_path):
    """A seeded corpus of cut and bit-flipped real checkpoints: CheckpointError or a loaded dict."""
    run, _ = trained_run
    data = (run / CHECKPOINT_DIR / LATEST).read_bytes()
    rng = np.random.default_rng(22)
    bad = tmp_path / "bad.pt"
    outcomes = {"error": 0, "loaded": 0}
    cases = [data[: int(n)] for n in rng.integers(0, len(data), 20)]
    for _ in range(20):
        flipped = bytearray(data)
        for i in rng.integers(0, len(data), 8):
            flipped[i] ^= 1 << int(rng.integers(8))
        cases.append(bytes(flipped))
    for case in cases:
        bad.write_bytes(case)
        try:
            load_training_checkpoint(bad)
            outcomes["loaded"] += 1
        except CheckpointError:
            outcomes["error"] += 1
    assert sum(outcomes.values()) == 40 and outcomes["error"] >= 20
