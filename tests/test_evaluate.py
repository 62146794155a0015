"""End-to-end test of ``python -m apr_learning.eval.evaluate``: two tiny exported policies in PianoEnv."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

SONG = "twinkle_two_hands"  # built-in two-hand piece
MAX_STEPS = 12


def _tiny_checkpoint(run_dir: Path, method: str, obs_dim: int, bias: float) -> Path:
    """A (64, 64) actor exported with the trainer's export_policy, plus a TensorBoard log."""
    from apr_learning.rl.config import make_config
    from apr_learning.rl.export import export_policy
    from apr_learning.rl.policy import ActorCritic
    from apr_learning.rl.tb import Logger

    torch.manual_seed(0)
    cfg = make_config("smoke", song=SONG, method=method, reference="unused.npz" if method == "apr" else None)
    agent = ActorCritic(obs_dim, 47, (16,), cfg.policy.init_log_std, cfg.policy.normalize_obs)
    with torch.no_grad():  # a distinct, clearly non-zero residual so the two rows differ
        agent.actor[-1].bias.fill_(bias)
    path = export_policy(agent, cfg, run_dir / "policy.pt")
    log = Logger(run_dir / "tb")  # the trainer's logger, tags and step unit (environment steps)
    for it in range(1, 7):
        scalars = {"charts/f1_train": 0.1 * it + (0.05 if method == "apr" else 0.0)}
        if method == "apr":
            scalars["charts/reward_style"] = 0.5 + 0.05 * it
        if it % 3 == 0:
            scalars["charts/f1_eval"] = 0.12 * it
        log.log(scalars, it * cfg.batch_size)
    log.close()
    return path


@pytest.fixture(scope="module")
def obs_dim() -> int:
    from apr_sim.env.piano_env import PianoEnv

    env = PianoEnv(SONG)
    try:
        return int(env.observation_dim)
    finally:
        getattr(env, "close", lambda: None)()


def test_evaluate_two_checkpoints_end_to_end(tmp_path: Path, obs_dim: int):
    from apr_learning.eval.rollout import load_rollout
    from apr_sim.media.render import video_frame_count

    ckpts = [
        _tiny_checkpoint(tmp_path / "runs" / "apr", "apr", obs_dim, 0.0),
        _tiny_checkpoint(tmp_path / "runs" / "pianomime", "pianomime", obs_dim, -1.0),
    ]
    out = tmp_path / "eval"
    cmd = [sys.executable, "-m", "apr_learning.eval.evaluate", "--song", SONG, "--out", str(out)]
    cmd += ["--max-steps", str(MAX_STEPS), "--include-ik-prior"]
    for c in ckpts:
        cmd += ["--checkpoint", str(c)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]

    # Table III: IK prior, PianoMime, APR, Δ
    with (out / "table.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["method"] for r in rows] == ["ik_prior", "pianomime", "apr", "delta_pct"]
    for r in rows[:3]:
        for m in ("f1", "cpsi", "bse", "fac"):
            v = float(r[m])
            assert np.isfinite(v) and v >= 0
        assert 0 < float(r["cpsi"]) < 1.5 and int(r["num_steps"]) == MAX_STEPS
    pm, apr, delta = rows[1], rows[2], rows[3]
    # tol[any-x86]: two different policies: the rows differ by far more than round-off
    assert float(pm["cpsi"]) != pytest.approx(
        float(apr["cpsi"]), rel=1e-6
    )  # different policies, different rows
    expected = (float(apr["cpsi"]) - float(pm["cpsi"])) / float(pm["cpsi"]) * 100
    # tol[any-x86]: Δ recomputed from the table's own printed values; rel 1e-6 ≫ ulp
    assert float(delta["cpsi"]) == pytest.approx(expected, rel=1e-6)
    md = (out / "table.md").read_text()
    assert "| Song | Method | F1 | cPSI | BSE | FAC |" in md and "Δ (%)" in md and "**Ours (APR)**" in md

    # rollouts re-score to the same numbers
    summary = json.loads((out / "scores.json").read_text())
    apr_npz = next(p for p in summary["files"]["rollouts"] if p.endswith("_apr.npz"))
    r = load_rollout(apr_npz)
    assert r.num_steps == MAX_STEPS and r.meta["method"] == "apr" and r.qpos is not None
    from apr_learning.eval.metrics import score_rollout

    # tol[any-x86]: the same stored rollout re-scored by the same float64 code; rel 1e-9 ≫ reordering
    assert score_rollout(r)["fac"] == pytest.approx(float(apr["fac"]), rel=1e-9)

    # learning curves: a decodable, non-blank PNG
    import matplotlib.image as mpimg

    pngs = list(out.glob("learning_curves_*.png"))
    assert len(pngs) == 1
    img = mpimg.imread(pngs[0])
    assert img.shape[0] > 200 and img.shape[1] > 400 and img[..., :3].std() > 0.05

    # one mp4 per method, reset frame + one per step, not blank
    videos = sorted(out.glob("video_*.mp4"))
    assert len(videos) == 3
    import imageio.v3 as iio

    for v in videos:
        assert video_frame_count(v) == MAX_STEPS + 1
        frames = iio.imread(v)
        assert frames.shape[0] == MAX_STEPS + 1 and frames.std() > 5
    if _audio_available():  # piano sound muxed in (the IK prior presses keys within 12 steps)
        assert all(_has_audio_stream(v) for v in videos), proc.stderr[-2000:]


def _audio_available() -> bool:
    from apr_sim.media.audio import AudioError, find_fluidsynth, find_soundfont

    try:
        find_fluidsynth(), find_soundfont()
    except AudioError:
        return False
    return True


def _has_audio_stream(path: Path) -> bool:
    import imageio_ffmpeg

    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-i", str(path)], capture_output=True, text=True)
    return "Audio:" in probe.stderr


def test_evaluate_errors(tmp_path: Path):
    from apr_learning.eval.evaluate import EvaluationError, evaluate

    with pytest.raises(EvaluationError, match="checkpoint not found"):
        evaluate([tmp_path / "nope.pt"], [SONG], tmp_path / "o")
    (tmp_path / "junk.pt").write_bytes(b"not a zip")
    with pytest.raises(EvaluationError, match="TorchScript"):
        evaluate([tmp_path / "junk.pt"], [SONG], tmp_path / "o")
    with pytest.raises(EvaluationError, match="nothing to evaluate"):
        evaluate([], [SONG], tmp_path / "o")
