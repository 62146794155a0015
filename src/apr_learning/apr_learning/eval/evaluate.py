"""``python -m apr_learning.eval.evaluate``: rollouts of exported policies → Table III, curves, videos.

For every song and every checkpoint (an exported ``policy.pt`` / ``policy.pt2``, read
with ``apr_sim.serve.policy_artifact`` and run under the EnvConfig it was trained with) the policy
plays the song once in ``apr_sim.env.piano_env.PianoEnv`` from a seeded reset, deterministically. Written into
``--out``:

* ``table.csv`` / ``table.md`` — the paper's Table III layout (per song: a row per method with F1,
  cPSI, BSE, FAC, and the Δ % row of APR against PianoMime); several songs make one table;
* ``scores.json`` — every metric of every rollout (``metrics.score_rollout``);
* ``learning_curves_<song>.png`` — ``charts/f1_eval`` (``charts/f1_train`` dashed) and
  ``charts/reward_style`` against iteration
  from each checkpoint's run folder (its parent) TensorBoard logs, one line per method;
* ``video_<song>_<method>.mp4`` — one frame per control step (+ the reset frame), with audio when
  fluidsynth is available (``apr_sim.media.render``);
* ``rollouts/<song>_<method>.npz`` — the recorded episodes (``apr_learning.eval.rollout`` format), which
  ``python -m apr_learning.eval.metrics`` re-scores.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np
from apr_hand.constants import CONTROL_DT
from apr_sim.serve.policy_artifact import (
    PolicyArtifactError,
    PolicyFileMissingError,
    env_config_from_metadata,
    read_metadata,
)
from apr_sim.serve.policy_artifact import act as policy_act
from apr_sim.serve.policy_artifact import load as load_artifact

from apr_learning.eval.metrics import score_rollout
from apr_learning.eval.rollout import Rollout, save_rollout
from apr_learning.eval.tables import MethodResult, markdown_table, method_label, write_csv, write_markdown
from apr_learning.rl.config import recorded_batch_size

if TYPE_CHECKING:
    from apr_sim.env.config import EnvConfig

IK_PRIOR_METHOD: Final[str] = "ik_prior"
# apr_learning.rl.train's TensorBoard tags (steps = environment steps; plotted per iteration).
DEFAULT_CURVE_TAGS: Final[dict[str, tuple[str, ...]]] = {
    "f1": ("charts/f1_eval", "charts/f1_train"),
    "style_reward": ("charts/reward_style",),
}


class EvaluationError(RuntimeError):
    """A checkpoint, song or environment cannot be evaluated (the message says what to fix)."""


# ------------------------------------------------------------------------------------------------
# Policies
# ------------------------------------------------------------------------------------------------


def policy_metadata(path: str | Path) -> dict[str, Any]:
    """The JSON metadata the exporter stored in the archive (``{}`` if there is none), read with
    ``apr_sim.serve.policy_artifact.read_metadata`` (no model load)."""
    try:
        return read_metadata(path, required=False)
    except PolicyArtifactError as exc:
        raise EvaluationError(str(exc)) from exc


@dataclass
class Method:
    """One row of the table: a loaded policy (or the IK prior alone, a zero residual)."""

    method: str
    label: str
    checkpoint: Path | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    module: Any = None  # PolicyArtifact.policy: one observation (obs_dim,) → residual (47,)

    @property
    def run_dir(self) -> Path | None:
        """The training run folder (TensorBoard logs): the checkpoint's parent."""
        return None if self.checkpoint is None else self.checkpoint.parent

    @property
    def trained_song(self) -> str | None:
        song = self.metadata.get("song") or self.metadata.get("config", {}).get("song")
        return None if song is None else str(song)

    def act(self, obs: np.ndarray, action_dim: int) -> np.ndarray:
        """Deterministic residual for one observation (zeros for the IK prior)."""
        if self.module is None:
            return np.zeros(action_dim, dtype=np.float32)
        try:
            action = policy_act(self.module, obs)
        except TypeError as exc:
            raise EvaluationError(f"{self.checkpoint}: {exc}") from exc
        if action.shape != (action_dim,):
            raise EvaluationError(
                f"{self.checkpoint}: policy returned {action.size} values, expected {action_dim}"
            )
        return action


def load_method(path: str | Path) -> Method:
    """Load an exported policy (``apr_sim.serve.policy_artifact``: ``.pt`` or ``.pt2``) and name its
    method from the metadata (else the run's config.yaml)."""
    path = Path(path)
    try:
        artifact = load_artifact(path, require_metadata=False)
    except PolicyFileMissingError as exc:
        raise EvaluationError(
            f"checkpoint not found: {exc} (or train with apr_learning.rl.train, which exports policy.pt)"
        ) from exc
    except PolicyArtifactError as exc:
        raise EvaluationError(str(exc)) from exc
    meta = artifact.metadata
    method = (
        meta.get("method") or meta.get("config", {}).get("method") or _method_from_run_config(path.parent)
    )
    if not method:
        raise EvaluationError(f"{path}: no 'method' in its metadata or {path.parent / 'config.yaml'}")
    return Method(method=str(method), label=method_label(str(method)), checkpoint=path,
                  metadata=meta, module=artifact.policy)  # fmt: skip


def _method_from_run_config(run_dir: Path) -> str | None:
    cfg = run_dir / "config.yaml"
    if not cfg.is_file():
        return None
    import yaml

    doc = yaml.safe_load(cfg.read_text()) or {}
    return doc.get("method") if isinstance(doc, dict) else None


def ik_prior_method() -> Method:
    """The IK prior alone (no hand residual, pedal following the goal: ``PianoEnv.prior_residual``):
    how natural is the un-learned controller?"""
    return Method(method=IK_PRIOR_METHOD, label=method_label(IK_PRIOR_METHOD))


def disambiguate_labels(methods: Sequence[Method]) -> None:
    """Two checkpoints of one method get their run folder's name appended to the label."""
    for m in methods:
        same = [o for o in methods if o.label == m.label]
        if len(same) > 1:
            for o in same:
                o.label = f"{o.label} [{o.run_dir.name if o.run_dir else o.method}]"


# ------------------------------------------------------------------------------------------------
# Environment and rollouts
# ------------------------------------------------------------------------------------------------


def env_config_for(metadata: dict[str, Any]) -> EnvConfig:
    """The EnvConfig a policy's metadata says it was trained with
    (``apr_sim.serve.policy_artifact.env_config_from_metadata``; the defaults when it records none)."""
    try:
        return env_config_from_metadata(metadata)
    except ValueError as exc:
        raise EvaluationError(
            f"the policy's recorded env settings are not a valid EnvConfig ({exc}): re-export it"
        ) from exc


def make_env(song: str, songs_dir: str | None, metadata: dict[str, Any]) -> Any:
    """A PianoEnv for ``song`` with the env settings the policy was trained with (if recorded)."""
    try:
        from apr_sim.env.piano_env import PianoEnv
    except ImportError as exc:
        raise EvaluationError(f"apr_sim.env.piano_env is not available ({exc})") from exc
    config = env_config_for(metadata)
    try:
        return PianoEnv(song, songs_dir=songs_dir, config=config)
    except Exception as exc:
        if type(exc).__name__ == "UnknownSongError":  # apr_sim.world.songs' error: name the fix
            raise EvaluationError(f"unknown song {song!r}: {exc} (pass --songs-dir or a MIDI path)") from exc
        raise


def run_episode(
    env: Any,
    policy: Callable[[np.ndarray], np.ndarray],
    *,
    seed: int = 0,
    max_steps: int | None = None,
    video_path: Path | None = None,
    audio: bool = True,
    progress: str | None = None,
) -> tuple[Rollout, Path | None]:
    """Play one episode (reset with ``seed``), recording every step's info; optionally film it.

    The video has one frame per control step plus the reset frame (``num_steps + 1``).
    """
    from apr_sim.env.episode import play

    control_dt = float(getattr(getattr(env, "config", None), "control_dt", CONTROL_DT))
    recorder = None
    if video_path is not None:
        from apr_sim.media.render import RenderConfig, VideoRecorder, env_scene_handles

        model, data, key_geoms = env_scene_handles(env)
        recorder = VideoRecorder(
            video_path, model, RenderConfig(), key_geoms, audio=audio, control_dt=control_dt
        )
    film = None if recorder is None else (lambda info: recorder.add_step(data, info))
    try:
        episode = play(
            env, policy, seed=seed, max_steps=max_steps, on_reset=film, on_step=film,
            record_qpos=True, progress=progress,
        )  # fmt: skip
    finally:
        path = recorder.close() if recorder is not None else None
    infos, rewards, qpos = episode.infos, episode.rewards, episode.qpos
    rollout = Rollout.from_infos(infos, control_dt=control_dt, seed=seed)
    rollout.reward_task = np.asarray(rewards, dtype=np.float64)
    rollout.qpos = np.stack(qpos) if qpos else None
    return rollout.validate(), path


# ------------------------------------------------------------------------------------------------
# The whole evaluation
# ------------------------------------------------------------------------------------------------


def _norm_song(s: str) -> str:
    return Path(s).stem.lower().replace("-", "_").replace(" ", "_")


def songs_for(method: Method, songs: Sequence[str]) -> list[str]:
    """A per-song policy plays its own song if it is among ``songs``; otherwise every song."""
    trained = method.trained_song
    if trained is not None:
        own = [
            s
            for s in songs
            if _norm_song(s) == _norm_song(trained) or _norm_song(trained).startswith(_norm_song(s))
        ]
        if own:
            return own[:1]
    return list(songs)


def curves_per_iteration(
    method: Method, curves: dict[str, tuple[np.ndarray, np.ndarray]]
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """TensorBoard steps (environment steps) → training iterations, via the run's batch size."""
    cfg = method.metadata.get("config") if isinstance(method.metadata.get("config"), dict) else {}
    batch = recorded_batch_size(cfg)
    if batch <= 0:
        return curves
    return {tag: (steps / batch, values) for tag, (steps, values) in curves.items()}


def _tag_list(text: str) -> tuple[str, ...]:
    return tuple(t.strip() for t in text.split(",") if t.strip())


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in text).strip("_") or "x"


class EnvCache:
    """One env per (song, env config), reused across methods (``reset(seed)`` restarts it alike)."""

    def __init__(self) -> None:
        self._envs: dict[tuple[str, str | None, str], Any] = {}

    def get(self, song: str, songs_dir: str | None, metadata: dict[str, Any]) -> Any:
        key = (song, songs_dir, json.dumps(_env_key(metadata), sort_keys=True, default=str))
        if key not in self._envs:
            self._envs[key] = make_env(song, songs_dir, metadata)
        return self._envs[key]

    def close(self) -> None:
        for env in self._envs.values():
            close = getattr(env, "close", None)
            if callable(close):
                close()
        self._envs.clear()


def _env_key(metadata: dict[str, Any]) -> Any:
    from apr_sim.env.config import env_config_to_dict

    return env_config_to_dict(env_config_for(metadata))


def _evaluate_one(
    env: Any, m: Method, out: Path, slug: str, *, seed: int, max_steps: int | None, video: bool, audio: bool
) -> tuple[MethodResult, Path, Path | None]:
    """Roll out one method on one env; save the rollout (and video); score it."""
    song_name = str(getattr(getattr(env, "song", None), "name", ""))
    obs_dim = m.metadata.get("obs_dim")
    if m.module is not None and obs_dim is not None and int(obs_dim) != int(env.observation_dim):
        raise EvaluationError(
            f"{m.checkpoint}: policy expects obs_dim {obs_dim} but the env for {song_name!r} has "
            f"{env.observation_dim}: evaluate with the env settings it was trained with"
        )
    rollout, vid = run_episode(
        env,
        (lambda o: env.prior_residual()) if m.module is None else (lambda o: m.act(o, env.action_dim)),
        seed=seed,
        max_steps=max_steps,
        video_path=out / f"video_{slug}.mp4" if video else None,
        audio=audio,
        progress=f"{song_name} / {m.label}",
    )
    checkpoint = str(m.checkpoint or "")
    rollout.meta.update(song=song_name, method=m.method, label=m.label, checkpoint=checkpoint)
    npz = save_rollout(out / "rollouts" / f"{slug}.npz", rollout)
    result = MethodResult(song_name, m.method, score_rollout(rollout), label=m.label, checkpoint=checkpoint)
    return result, npz, vid


def evaluate(
    checkpoints: Sequence[str | Path],
    songs: Sequence[str],
    out_dir: str | Path,
    *,
    songs_dir: str | None = None,
    video: bool = True,
    audio: bool = True,
    include_ik_prior: bool = False,
    max_steps: int | None = None,
    seed: int = 0,
    curve_tags: dict[str, tuple[str, ...]] | None = None,
) -> dict[str, Any]:
    """Evaluate every checkpoint on its songs; write the table, curves and videos into ``out_dir``.

    Returns a summary dict (results, paths of every file written, the Markdown table).
    """
    from apr_learning.eval.plots import plot_learning_curves
    from apr_learning.eval.tb_reader import read_scalars

    if not songs:
        raise EvaluationError("give at least one --song")
    methods = [load_method(c) for c in checkpoints]
    if include_ik_prior:
        methods.insert(0, ik_prior_method())
    if not methods:
        raise EvaluationError(
            "nothing to evaluate: give --checkpoint PATH (repeatable) or --include-ik-prior"
        )
    disambiguate_labels(methods)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tags = dict(DEFAULT_CURVE_TAGS if curve_tags is None else curve_tags)
    results: list[MethodResult] = []
    files: dict[str, list[str]] = {"videos": [], "rollouts": [], "plots": []}
    used_slugs: set[str] = set()
    envs = EnvCache()
    try:
        for song in songs:
            curves: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
            for m in methods:
                if song not in songs_for(m, songs):
                    continue
                env = envs.get(song, songs_dir, m.metadata)
                song_name = str(getattr(getattr(env, "song", None), "name", song))
                slug = _slug(f"{song_name}_{m.method}")
                while slug in used_slugs:
                    slug += "_2"
                used_slugs.add(slug)
                result, npz, vid = _evaluate_one(
                    env, m, out, slug, seed=seed, max_steps=max_steps, video=video, audio=audio
                )
                results.append(result)
                files["rollouts"].append(str(npz))
                if vid is not None:
                    files["videos"].append(str(vid))
                if m.run_dir is not None:
                    curves[m.label] = curves_per_iteration(m, read_scalars(m.run_dir, sum(tags.values(), ())))
            if curves:
                png = out / f"learning_curves_{_slug(song)}.png"
                files["plots"].append(str(plot_learning_curves(curves, tags, png, title=song)))
    finally:
        envs.close()
    if not results:
        raise EvaluationError(f"no checkpoint matched the songs {list(songs)}")
    csv_path = write_csv(out / "table.csv", results)
    md_path = write_markdown(
        out / "table.md", results, title="Quantitative comparison (paper Table III layout)"
    )
    summary = {
        "songs": list(songs),
        "seed": seed,
        "max_steps": max_steps,
        "results": [dataclasses.asdict(r) for r in results],
        "files": {"table_csv": str(csv_path), "table_md": str(md_path), **files},
    }
    (out / "scores.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    summary["markdown"] = markdown_table(results)
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m apr_learning.eval.evaluate",
        description="Deterministic rollouts of policies → Table III (CSV + Markdown), plots, videos.",
    )
    parser.add_argument("--checkpoint", action="append", default=[], type=Path, help="policy.pt (repeatable)")
    parser.add_argument("--song", action="append", default=[], help="song name or MIDI path (repeatable)")
    parser.add_argument(
        "--songs-dir", default=None, help="extra songs folder for apr_sim.world.songs.load_song"
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--no-video", action="store_true", help="skip the mp4s (much faster)")
    parser.add_argument("--no-audio", action="store_true", help="videos without synthesised sound")
    parser.add_argument(
        "--include-ik-prior", action="store_true", help="add the IK prior alone as a method row"
    )
    parser.add_argument("--max-steps", type=int, default=None, help="cap each rollout at N control steps")
    parser.add_argument("--seed", type=int, default=0, help="env reset seed")
    parser.add_argument(
        "--f1-tags",
        default=",".join(DEFAULT_CURVE_TAGS["f1"]),
        help="TensorBoard tags of the F1 panel (comma list)",
    )
    parser.add_argument(
        "--style-tags",
        default=",".join(DEFAULT_CURVE_TAGS["style_reward"]),
        help="tags of the style-reward panel",
    )
    args = parser.parse_args(argv)
    if args.max_steps is not None and args.max_steps < 1:
        parser.error("--max-steps must be >= 1")
    try:
        summary = evaluate(
            args.checkpoint,
            args.song or ["stan"],
            args.out,
            songs_dir=args.songs_dir,
            video=not args.no_video,
            audio=not args.no_audio,
            include_ik_prior=args.include_ik_prior,
            max_steps=args.max_steps,
            seed=args.seed,
            curve_tags={"f1": _tag_list(args.f1_tags), "style_reward": _tag_list(args.style_tags)},
        )
    except EvaluationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(summary["markdown"])
    print(f"wrote {args.out}:")
    for key, val in summary["files"].items():
        for p in [val] if isinstance(val, str) else val:
            print(f"  {key:10s} {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
