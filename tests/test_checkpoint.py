"""Atomic checkpoints: round trip, pruning, RNG restore, corrupt-file fallback, crash-safe writes."""

import os
import subprocess
import sys
import textwrap

import pytest
import torch
from apr_learning.rl.checkpoint import (
    CHECKPOINT_DIR,
    CheckpointError,
    atomic_torch_save,
    find_resume_checkpoint,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)


def test_round_trip_and_pruning(tmp_path):
    for it in range(1, 6):
        save_checkpoint(tmp_path, {"iteration": it, "w": torch.full((3,), float(it))}, best=(it == 2), keep=2)
    ckdir = tmp_path / CHECKPOINT_DIR
    assert sorted(p.name for p in ckdir.iterdir()) == [
        "best.pt",
        "iter_000004.pt",
        "iter_000005.pt",
        "latest.pt",
    ]
    assert load_checkpoint(ckdir / "latest.pt")["iteration"] == 5
    assert load_checkpoint(ckdir / "best.pt")["iteration"] == 2
    assert find_resume_checkpoint(tmp_path) == ckdir / "latest.pt"


def test_rng_state_restores_the_same_draws():
    torch.manual_seed(0)
    state = rng_state()
    a = torch.randn(5)
    set_rng_state(state)
    assert torch.equal(torch.randn(5), a)


def test_corrupt_latest_falls_back_to_numbered(tmp_path):
    save_checkpoint(tmp_path, {"iteration": 3}, keep=2)
    latest = tmp_path / CHECKPOINT_DIR / "latest.pt"
    latest.write_bytes(latest.read_bytes()[:20])  # a torn file (what a non-atomic writer leaves)
    with pytest.raises(CheckpointError, match="unreadable"):
        load_checkpoint(latest)
    found = find_resume_checkpoint(tmp_path)
    assert found is not None and found.name == "iter_000003.pt"
    assert find_resume_checkpoint(tmp_path / "nothing") is None
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")


def test_kill_during_writes_never_leaves_a_torn_file(tmp_path):
    """SIGKILL a process that rewrites a big checkpoint in a loop: the file is always loadable."""
    target = tmp_path / "ck.pt"
    atomic_torch_save({"k": 0, "w": torch.zeros(1)}, target)
    code = textwrap.dedent(f"""
        import torch, sys
        from apr_learning.rl.checkpoint import atomic_torch_save
        w = torch.randn(2_000_000)
        k = 0
        print("ready", flush=True)
        while True:
            k += 1
            atomic_torch_save({{"k": k, "w": w}}, {str(target)!r})
    """)
    for delay in (0.3, 0.55, 0.8):
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready"
        try:
            proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        state = torch.load(target, weights_only=False)
        assert "k" in state and state["w"].numel() in (1, 2_000_000)
    # stray tmp files of killed writers are hidden dot-files, never the target name
    assert all(p.name.startswith(".") or p.name == "ck.pt" for p in tmp_path.iterdir())
    assert os.path.getsize(target) > 0
