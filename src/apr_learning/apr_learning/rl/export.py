"""Export a trained policy for apr_sim.serve.policy_server: TorchScript and torch.export.

``policy.pt`` maps a raw observation float32[obs_dim] (or a batch (B, obs_dim)) to the
deterministic residual action float32[47] = clip(μ_θ(normalise(obs)), ±clip_action). The
observation normalisation is frozen inside; JSON metadata (obs_dim, act_dim, song, method,
config, env_config, iteration) rides in ``_extra_files["metadata.json"]``.

Alongside it, ``policy.pt2`` is the same module as a ``torch.export`` program (TorchScript is
deprecated in this torch): input (B, obs_dim) with a dynamic batch B >= 1, the same normalisation
inside, the same metadata in its ``extra_files``.

Read either with ``apr_sim.serve.policy_artifact.load`` (module, metadata, obs_dim, training EnvConfig);
``load_exported`` here is its (module, metadata) shorthand.

CLI: ``python -m apr_learning.rl.export runs/NAME [--checkpoint best|latest|PATH] [--out FILE]
[--import MODULE]`` (``--import``: the module that registers a method of your own).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import warnings
from pathlib import Path
from typing import Any

import torch
from apr_sim.serve.policy_artifact import METADATA_FILE, PROGRAM_SUFFIX
from apr_sim.serve.policy_artifact import load as load_artifact
from torch import nn

from apr_learning.methods import import_methods
from apr_learning.rl.checkpoint import (
    BEST,
    CHECKPOINT_DIR,
    EXPORT_KEYS,
    LATEST,
    CheckpointError,
    load_training_checkpoint,
)
from apr_learning.rl.config import ConfigError, TrainConfig
from apr_learning.rl.config_tree import to_dict
from apr_learning.rl.policy import ActorCritic

EXPORT_FORMAT = "apr_policy/1"


class ExportedPolicy(nn.Module):
    """Frozen deterministic actor: (obs - μ)/σ clipped, MLP mean, clipped residual."""

    def __init__(self, agent: ActorCritic, clip_action: float) -> None:
        super().__init__()
        self.actor = copy.deepcopy(agent.actor).float().cpu()
        self.register_buffer("obs_mean", agent.obs_norm.mean32.float().cpu().clone())
        self.register_buffer("obs_inv_std", agent.obs_norm.inv_std32.float().cpu().clone())
        self.normalize = bool(agent.normalize_obs)
        self.obs_clip = float(agent.obs_norm.clip)
        self.clip_action = float(clip_action)
        self.obs_dim = int(agent.obs_dim)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.to(torch.float32)
        if x.shape[-1] != self.obs_dim:
            raise RuntimeError("observation has the wrong length for this policy (see metadata obs_dim)")
        if self.normalize:
            x = torch.clamp((x - self.obs_mean) * self.obs_inv_std, -self.obs_clip, self.obs_clip)
        return torch.clamp(self.actor(x), -self.clip_action, self.clip_action)


def export_policy(
    agent: ActorCritic, cfg: TrainConfig, path: str | Path, extra: dict[str, Any] | None = None
) -> Path:
    """Script ``agent``'s deterministic actor into ``path`` with metadata; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module = torch.jit.script(ExportedPolicy(agent, cfg.policy.clip_action).eval())
    meta = {
        "format": EXPORT_FORMAT,
        "obs_dim": int(agent.obs_dim),
        "act_dim": int(agent.act_dim),
        "song": cfg.song,
        "method": cfg.method,
        "residual_scale": cfg.env.residual_scale,
        "config": cfg.to_dict(),
        "env_config": to_dict(cfg.env),  # what piano_sim / evaluate rebuild the env from
        **(extra or {}),
    }
    tmp = path.with_name(f".{path.name}.tmp")
    torch.jit.save(module, str(tmp), _extra_files={METADATA_FILE: json.dumps(meta)})
    tmp.replace(path)
    try:
        export_program(ExportedPolicy(agent, cfg.policy.clip_action).eval(), program_path(path), meta)
    except Exception as exc:  # noqa: BLE001 - the TorchScript file above is the primary export
        warnings.warn(f"torch.export of {path} failed ({exc}); only the TorchScript file was written",
                      stacklevel=2)  # fmt: skip
    return path


def program_path(path: str | Path) -> Path:
    """The torch.export file written beside a TorchScript export (``policy.pt`` → ``policy.pt2``)."""
    return Path(path).with_suffix(PROGRAM_SUFFIX)


def export_program(module: ExportedPolicy, path: str | Path, meta: dict[str, Any]) -> Path:
    """``module`` as a torch.export program (dynamic batch) with ``meta`` in its extra files."""
    path = Path(path)
    batch = torch.export.Dim("batch", min=1)
    example = torch.zeros(2, module.obs_dim)
    with torch.no_grad():
        program = torch.export.export(module, (example,), dynamic_shapes=({0: batch},))
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")  # torch.export wants the .pt2 suffix
    torch.export.save(program, str(tmp), extra_files={METADATA_FILE: json.dumps(meta)})
    tmp.replace(path)
    return path


def load_exported(path: str | Path) -> tuple[Any, dict[str, Any]]:
    """(module, metadata) of an exported policy: TorchScript, or a ``.pt2`` torch.export program
    (whose module takes batches (B, obs_dim) only). ``apr_sim.serve.policy_artifact.load`` gives the
    rest (obs_dim, the training EnvConfig); a ``PolicyArtifactError`` says what is wrong."""
    artifact = load_artifact(path)
    return artifact.module, artifact.metadata


def agent_from_checkpoint(state: dict[str, Any]) -> tuple[ActorCritic, TrainConfig]:
    """Rebuild the actor-critic and config stored in a training checkpoint (``CheckpointError`` when
    its config or weights do not fit together)."""
    try:
        cfg = TrainConfig.from_dict(state["config"])
        p = cfg.policy
        agent = ActorCritic(
            state["obs_dim"], state["act_dim"], p.hidden_sizes, p.init_log_std, p.normalize_obs
        )
        agent.load_state_dict(state["agent"])
    except (ConfigError, KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(
            f"checkpoint does not rebuild its policy ({type(exc).__name__}: {exc}); was it written by "
            "apr_learning.rl.train?"
        ) from exc
    return agent, cfg


def export_run(run_dir: str | Path, checkpoint: str = "best", out: str | Path | None = None) -> Path:
    """Export ``run_dir``'s best (falls back to latest) or named checkpoint to ``run_dir/policy.pt``."""
    run_dir = Path(run_dir)
    if checkpoint in ("best", "latest"):
        names = [BEST, LATEST] if checkpoint == "best" else [LATEST]
        paths = [run_dir / CHECKPOINT_DIR / n for n in names]
        found = [p for p in paths if p.is_file()]
        if not found:
            raise CheckpointError(
                f"no checkpoint in {run_dir / CHECKPOINT_DIR}: train first (apr_learning.rl.train)"
            )
        ckpt = found[0]
    else:
        ckpt = Path(checkpoint)
    state = load_training_checkpoint(ckpt, EXPORT_KEYS)  # data only: a file needing code is refused
    agent, cfg = agent_from_checkpoint(state)
    extra = {
        "iteration": int(state["iteration"]),
        "checkpoint": str(ckpt),
        "best_f1": state.get("best_f1"),
    }
    if state.get("env_config"):  # as the run recorded it (older checkpoints: rebuilt from cfg)
        extra["env_config"] = state["env_config"]
    return export_policy(agent, cfg, out or run_dir / "policy.pt", extra)


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", help="run folder written by apr_learning.rl.train")
    ap.add_argument("--checkpoint", default="best", help="best (default), latest, or a checkpoint path")
    ap.add_argument("--out", default=None, help="output file (default RUN_DIR/policy.pt)")
    ap.add_argument("--import", dest="imports", action="append", default=[], metavar="MODULE",
                    help="module or .py file that registers the run's method (repeatable)")  # fmt: skip
    args = ap.parse_args(argv)
    try:
        for spec in args.imports:
            import_methods(spec)
        path = export_run(args.run_dir, args.checkpoint, args.out)
    except (CheckpointError, ConfigError) as exc:
        print(f"export: error: {exc}", file=sys.stderr)
        return 2
    print(f"exported {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
