"""The IK prior alone under the default (paper/PianoMime) world and each ablation option.

    python -m apr_learning.eval.prior_ablation --song stan --song ode_to_joy --song rousseau_twinkle \\
        --songs-dir DIR --reference-bag bags/synthetic_reference --out docs/prior_ablation.md

For every (song, option): one deterministic episode of the IK prior alone (no hand residual, the
pedal on the goal), scored with F1 (per-step, RoboPianist) and cPSI/BSE/FAC; the reference clip's
own cPSI/BSE/FAC beside them (where APR pulls the policy). ``--residual-probe`` also measures how
far each residual mode lets a policy move the posture: a constant δa = ±1 on every finger flexion
actuator (J3 and the J0 tendon of the long fingers) for the whole episode, against the prior alone.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np

OPTION_NOTES: Final[dict[str, str]] = {
    "default": "paper/PianoMime world: MJCF physics and forearm slides, closed-loop PianoMime QP prior",
    "wide_slides": "this project's slides before issue 19 (PhysicsConfig.forearm_slides='wide')",
    "distal_coupling": "+ J1 = J2 joint equality (PhysicsConfig.distal_coupling)",
    "relaxed_ik": "+ REST_POSTURE and J1-J2 coupling tasks in the IK (IKConfig.relaxed())",
    "open_loop": "prior from its own last solution, never the sim (ik_loop='open')",
    "cached": "open-loop prior cached per song (ik_loop='cached')",
    "shipped_before": "equality + relaxed IK + cached + wide slides (this project's first default)",
}


def option_config(name: str, residual_mode: str = "ctrl_range"):
    """The EnvConfig of a named option."""
    from apr_sim.env.config import EnvConfig
    from apr_sim.world.env_model import PhysicsConfig
    from apr_sim.world.ik import IKConfig

    coupled = PhysicsConfig(distal_coupling=True, forearm_slides="wide")
    configs = {
        "default": EnvConfig(),
        "wide_slides": EnvConfig(physics=PhysicsConfig(forearm_slides="wide")),
        "distal_coupling": EnvConfig(physics=PhysicsConfig(distal_coupling=True)),
        "relaxed_ik": EnvConfig(ik=IKConfig.relaxed()),
        "open_loop": EnvConfig(ik_loop="open"),
        "cached": EnvConfig(ik_loop="cached"),
        "shipped_before": EnvConfig(physics=coupled, ik=IKConfig.relaxed(), ik_loop="cached"),
    }
    if name not in configs:
        raise ValueError(f"unknown option {name!r}: use one of {', '.join(configs)}")
    from dataclasses import replace

    return replace(configs[name], residual_mode=residual_mode)


def play(env, residual_fn) -> tuple[dict[str, float], np.ndarray]:
    """One episode through ``evaluate.run_episode`` (the tables' episode and scores): F1 and
    cPSI/BSE/FAC, and the hand joints (T, 2, 24). ``residual_fn(env)`` gives each step's δa."""
    from apr_learning.eval.evaluate import run_episode
    from apr_learning.eval.metrics import score_rollout

    rollout, _ = run_episode(env, lambda _obs: residual_fn(env), seed=0)
    scores = score_rollout(rollout)
    return {k: scores[k] for k in ("f1", "cpsi", "bse", "fac")}, rollout.hand_joints


def flexion_actuators() -> np.ndarray:
    """Action indices of the finger flexion actuators (J3 and J0 of FF/MF/RF/LF) of both hands."""
    from apr_hand.spec import ACTUATORS, NUM_ACTUATORS_PER_HAND

    names = [f"A_{f}{j}" for f in ("FF", "MF", "RF", "LF") for j in ("J3", "J0")]
    one = [ACTUATORS.index(n) for n in names]
    return np.array(one + [i + NUM_ACTUATORS_PER_HAND for i in one])


def residual_probe(song: str, songs_dir: str | None) -> list[dict[str, Any]]:
    """Per residual mode and sign: how far δa = ±1 on the flexion actuators moves the long fingers."""
    from apr_hand.spec import HAND_JOINTS, LONG_FINGER_JOINTS
    from apr_sim.env.piano_env import PianoEnv

    cols = [HAND_JOINTS.index(j) for js in LONG_FINGER_JOINTS.values() for j in js]
    idx = flexion_actuators()
    rows = []
    for mode in ("ctrl_range", "absolute"):
        env = PianoEnv(song, songs_dir=songs_dir, config=option_config("default", mode))
        base, q0 = play(env, lambda e: e.prior_residual())
        for sign in (+1.0, -1.0):

            def push(e, s=sign):
                r = e.prior_residual()
                r[idx] = s
                return r

            scores, q = play(env, push)
            dq = np.abs(q[:, :, cols] - q0[:, :, cols]).mean()
            deltas = {f"d_{k}": scores[k] - base[k] for k in ("f1", "cpsi", "bse", "fac")}
            rows.append({"song": song, "mode": mode, "sign": sign, "mean_abs_dq_rad": float(dq), **deltas})
    return rows


def markdown(
    rows: list[dict[str, Any]], reference: dict[str, float] | None, probe: list[dict[str, Any]]
) -> str:
    lines = ["| song | option | F1 | cPSI | BSE | FAC |", "|---|---|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(
            f"| `{r['song']}` | {r['option']} | {r['f1']:.3f} | "
            f"{r['cpsi']:.3f} | {r['bse']:.3f} | {r['fac']:.3f} |"
        )
    if reference:
        lines.append(
            f"| reference clip | {reference['source']} | – | {reference['cpsi']:.3f} | "
            f"{reference['bse']:.3f} | {reference['fac']:.3f} |"
        )
    lines += ["", "Options:"] + [
        f"- `{k}`: {v}" for k, v in OPTION_NOTES.items() if any(r["option"] == k for r in rows)
    ]
    if probe:
        lines += [
            "",
            "Residual probe (δa = ±1 on every finger flexion actuator for the whole episode, default world):",
            "",
        ]
        lines += [
            "| song | residual mode | δa | mean abs Δq (rad) | ΔF1 | ΔcPSI | ΔBSE | ΔFAC |",
            "|---|---|---:|---:|---:|---:|---:|---:|",
        ]
        for p in probe:
            lines.append(
                f"| `{p['song']}` | {p['mode']} | {p['sign']:+.0f} | {p['mean_abs_dq_rad']:.4f} | "
                f"{p['d_f1']:+.3f} | "
                f"{p['d_cpsi']:+.3f} | {p['d_bse']:+.3f} | {p['d_fac']:+.3f} |"
            )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m apr_learning.eval.prior_ablation", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--song", action="append", required=True, help="song (repeatable)")
    ap.add_argument("--songs-dir", default=None)
    ap.add_argument(
        "--option", action="append", default=None, choices=list(OPTION_NOTES), help="default: all"
    )
    ap.add_argument("--reference-bag", default=None, help="bag whose own cPSI/BSE/FAC go in the last row")
    ap.add_argument(
        "--residual-probe", action="store_true", help="also measure what each residual mode can move"
    )
    ap.add_argument("--out", type=Path, default=None, help="write the Markdown table (and a .json beside it)")
    args = ap.parse_args(argv)
    from apr_sim.env.piano_env import PianoEnv

    rows = []
    for song in args.song:
        for name in args.option or list(OPTION_NOTES):
            env = PianoEnv(song, songs_dir=args.songs_dir, config=option_config(name))
            scores, _ = play(env, lambda e: e.prior_residual())
            rows.append({"song": env.song.name, "option": name, **scores})
            print(
                f"{env.song.name:20s} {name:16s} " + " ".join(f"{k}={v:.3f}" for k, v in scores.items()),
                flush=True,
            )
    reference = None
    if args.reference_bag:
        from apr_learning.eval.metrics import score_bag

        m = score_bag(args.reference_bag)
        reference = {"source": Path(args.reference_bag).name, **{k: m[k] for k in ("cpsi", "bse", "fac")}}
    probe = (
        [p for song in args.song[:1] for p in residual_probe(song, args.songs_dir)]
        if args.residual_probe
        else []
    )
    text = markdown(rows, reference, probe)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
        args.out.with_suffix(".json").write_text(
            json.dumps({"rows": rows, "reference": reference, "probe": probe}, indent=2)
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
