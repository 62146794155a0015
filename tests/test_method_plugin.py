"""A method of your own in one file: registered here, trained through the real ``train`` CLI at the
smoke preset, checkpointed, resumed and exported; the same class reached from a fresh process by
``--import``. The walk-through in docs/training.md ("Add your own method") is this test."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
from apr_learning.methods import Method, method_names, register_method, unregister_method
from apr_learning.rl.config_tree import ConfigError

SONG = "c_major_scale"


@dataclass(frozen=True)
class PostureSettings:
    """A hand-written posture prior: reward joints near zero."""

    weight: float = 0.2
    """w_aux of the hybrid reward."""
    scale: float = 2.0
    """r_aux = exp(-scale · mean q²) over both hands' 24 joints."""

    def validate(self) -> None:
        if self.scale <= 0:
            raise ConfigError(f"posture_penalty.scale must be > 0, got {self.scale}")


class PosturePenalty(Method):
    """A trivial posture term: a per-step reward from the joint angles, and a count it checkpoints."""

    name = "posture_penalty"
    label = "Posture penalty"
    Settings = PostureSettings
    presets = {"smoke": PostureSettings(weight=0.3)}
    step_keys = ("hand_joints",)

    def __init__(self, settings, context):
        super().__init__(settings, context)
        self.rollouts = 0

    def aux_weight(self) -> float:
        return self.settings.weight

    def step_reward(self, step: Mapping[str, torch.Tensor]) -> torch.Tensor:
        q = step["hand_joints"]  # (N, 2, 24)
        return torch.exp(-self.settings.scale * q.square().mean(dim=(-2, -1))).float()

    def update(self, storage) -> dict[str, float]:
        self.rollouts += 1
        return {"rollouts": float(self.rollouts)}

    def iteration_scalars(self, storage, stats) -> dict[str, float]:
        return {
            "charts/reward_posture": float(storage.r_aux.mean()),
            "charts/posture_rollouts": stats["rollouts"],
        }

    def state_dict(self) -> dict:
        return {"rollouts": self.rollouts}

    def load_state_dict(self, state) -> None:
        self.rollouts = int(state["rollouts"])


@pytest.fixture
def registered():
    register_method(PosturePenalty)
    yield PosturePenalty
    unregister_method(PosturePenalty.name)


def tb_scalars(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(run_dir / "tb"))
    ea.Reload()
    return {tag: [(e.step, e.value) for e in ea.Scalars(tag)] for tag in ea.Tags()["scalars"]}


def test_a_fourth_method_trains_resumes_and_exports_through_the_cli(registered, tmp_path, capsys):
    from apr_learning.rl.checkpoint import load_checkpoint
    from apr_learning.rl.config import load_config
    from apr_learning.rl.export import load_exported
    from apr_learning.rl.export import main as export_main
    from apr_learning.rl.train import main as train_main
    from apr_learning.rl.train_cli import cli_leaves

    assert method_names()[-1] == "posture_penalty" and "posture_penalty.scale" in cli_leaves()
    run = tmp_path / "run"
    argv = ["--song", SONG, "--method", "posture_penalty", "--preset", "smoke", "--out", str(run),
            "--iterations", "2", "--num-workers", "1", "--set", "posture_penalty.scale=3",
            "--set", "eval.max_steps=16", "--no-progress"]  # fmt: skip
    assert train_main(argv) == 0
    cfg = load_config(run)
    assert cfg.method_settings == PostureSettings(weight=0.3, scale=3.0)  # its smoke preset, then --set
    state = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert state["iteration"] == 2 and state["method"] == {"rollouts": 2}
    scalars = tb_scalars(run)
    rewards = [v for _, v in scalars["charts/reward_posture"]]
    assert len(rewards) == 2 and all(0.0 < r <= 1.0 for r in rewards)  # computed per step, in (0, 1]
    # the hybrid reward used it: r_total = w_G r^G + w_aux r_aux, iteration by iteration
    totals, tasks = scalars["charts/reward_total"], scalars["charts/reward_task"]
    for (_, total), (_, task), r in zip(totals, tasks, rewards, strict=True):
        # tol[any-x86]: three float32 means of the same rollout, re-summed: ~1e-7 relative
        assert total == pytest.approx(task + 0.3 * r, rel=1e-5, abs=1e-6)

    # resume: the method's own state comes back from the checkpoint and goes on counting
    assert train_main(["--resume", str(run), "--iterations", "3", "--no-progress"]) == 0
    state = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert state["iteration"] == 3 and state["method"] == {"rollouts": 3}
    assert [s for s, _ in tb_scalars(run)["charts/posture_rollouts"]] == [64, 128, 192]
    _module, meta = load_exported(run / "policy.pt")
    assert meta["method"] == "posture_penalty" and meta["iteration"] == 3
    assert export_main([str(run), "--checkpoint", "latest", "--out", str(tmp_path / "p.pt")]) == 0
    capsys.readouterr()

    # a fresh process sees the method through --import (the plugin is this file, imported by path)
    plugin = tmp_path / "posture_plugin.py"
    plugin.write_text(
        "import sys\n"
        f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "from apr_learning.methods import register_method\n"
        "from test_method_plugin import PosturePenalty\n"
        "register_method(PosturePenalty)\n"
    )
    exported = subprocess.run(
        [sys.executable, "-m", "apr_learning.rl.export", str(run), "--import", str(plugin), "--out",
         str(tmp_path / "q.pt")], capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert exported.returncode == 0, exported.stderr[-2000:]
    # ... and without it the run is refused with the fix named
    refused = subprocess.run(
        [sys.executable, "-m", "apr_learning.train", "--resume", str(run), "--no-progress"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert refused.returncode != 0 and "method 'posture_penalty' unknown" in refused.stderr
    assert "--import" in refused.stderr


def test_registry_refuses_what_cannot_work(registered):
    with pytest.raises(ValueError, match="taken"):
        register_method(type("Other", (PosturePenalty,), {}))  # another class, same name
    register_method(PosturePenalty)  # the same class again: a no-op
    with pytest.raises(ValueError, match="identifier"):
        register_method(type("Bad", (Method,), {"name": "has-dash"}))
    with pytest.raises(TypeError, match="dataclass"):
        register_method(type("NoSettings", (Method,), {"name": "nosettings", "Settings": dict}))
    from apr_learning.rl.config import make_config

    with pytest.raises(ConfigError, match="scale must be > 0"):
        make_config("smoke", method="posture_penalty", **{"posture_penalty.scale": 0})
    with pytest.raises(ConfigError, match="setting of method 'posture_penalty'"):
        make_config("smoke", method="task", **{"posture_penalty.scale": 1})
