"""Nothing breaks for users of the flat config: every run folder under results/ still loads with its
values, a run folder written before the typed config resumes, evaluates and exports, and every
flag and ``--set`` key the README, docs and scripts show is still accepted."""

from __future__ import annotations

import re
import shlex
import shutil
from pathlib import Path

import pytest
import yaml
from apr_learning.rl.config import expand_legacy, load_config, make_config, resolve_key
from apr_learning.rl.config_tree import flatten

REPO = Path(__file__).resolve().parents[1]
LEGACY = REPO / "tests" / "data" / "legacy_run_v1"
# Old flat key -> its key in the tree, for the values checked below.
MOVED = {
    "num_envs": "ppo.num_envs",
    "num_steps": "ppo.num_steps",
    "hidden_sizes": "policy.hidden_sizes",
    "eval_every": "eval.every",
    "num_workers": "run.num_workers",
    "residual_scale": "env.residual_scale",
    "learning_rate": "ppo.learning_rate",
    "seed": "seed",
    "song": "song",
    "method": "method",
}


def old_run_configs() -> list[Path]:
    return sorted(REPO.glob("results/**/config.yaml")) + [LEGACY / "run_apr" / "config.yaml"]


def test_every_run_folder_under_results_still_loads_with_its_values():
    paths = old_run_configs()
    assert len(paths) >= 10  # results/ holds the grids' run folders
    for path in paths:
        raw = yaml.safe_load(path.read_text())
        cfg = load_config(path.parent)
        values = flatten(cfg.to_dict())
        for old, new in MOVED.items():
            want = raw[old] if old in raw else raw.get(new)
            assert values[new] == want, (path, old)
        for key, value in (raw.get("env_overrides") or {}).items():  # the old untyped route into the env
            assert flatten(cfg.to_dict()["env"]).get(key, value) == value or isinstance(value, dict), (
                path,
                key,
            )
        if raw.get("method") == "apr" and "w_style" in raw:
            assert (
                cfg.method_settings.w_style == raw["w_style"]
                and cfg.method_settings.replay_size == raw["replay_size"]
            )


def test_a_run_written_before_the_typed_config_resumes_evaluates_and_exports(tmp_path, monkeypatch):
    from apr_learning.eval.evaluate import main as evaluate_main
    from apr_learning.rl.checkpoint import load_checkpoint
    from apr_learning.rl.export import main as export_main
    from apr_learning.rl.train import main as train_main

    run = tmp_path / "run_apr"
    shutil.copytree(LEGACY / "run_apr", run)
    old = yaml.safe_load((run / "config.yaml").read_text())
    assert "env_overrides" in old and "disc" in load_checkpoint(
        run / "checkpoints" / "latest.pt"
    )  # the old layout
    monkeypatch.chdir(REPO)  # its reference path is relative to the repository, as it was written
    cfg = load_config(run)
    assert (cfg.env.lookahead, cfg.policy.hidden_sizes, cfg.method_settings.disc_hidden_sizes) == (
        5,
        (4,),
        (8,),
    )
    # evaluate and export what it left, as it is
    argv = ["--checkpoint", str(run / "policy.pt"), "--song", "c_major_scale", "--out",
            str(tmp_path / "eval"), "--no-video", "--no-audio", "--max-steps", "16"]  # fmt: skip
    assert evaluate_main(argv) == 0
    assert (tmp_path / "eval" / "table.md").is_file()
    assert export_main([str(run), "--checkpoint", "latest", "--out", str(tmp_path / "old.pt")]) == 0
    # resume: the discriminator's state from the old checkpoint's top level, one more iteration
    assert train_main(["--resume", str(run), "--iterations", "3", "--no-progress", "--num-workers", "1"]) == 0
    state = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert state["iteration"] == 3 and len(state["method"]["replay"]["rows"]) == 200  # full: 3 x 64 x 2 > 200
    assert load_config(run).env.lookahead == 5  # rewritten as the tree, same values
    assert "ppo" in yaml.safe_load((run / "config.yaml").read_text())


def doc_texts() -> dict[Path, str]:
    files = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    files += [*sorted((REPO / "scripts").glob("*.sh")), *sorted(REPO.glob("results/*/README.md"))]
    return {p: p.read_text() for p in files}


def test_every_set_key_in_the_docs_still_works():
    cfg = make_config("paper", method="apr", reference="ref.npz")
    keys = set()
    for path, text in doc_texts().items():
        for key in re.findall(r"--set\s+['\"]?([A-Za-z_][\w.]*)=", text):
            # placeholders, and the example method of "Add your own method" (tests/test_method_plugin.py)
            if key not in ("key", "KEY") and not key.startswith("posture_penalty."):
                keys.add((path.name, key))
    assert len(keys) >= 6
    for _where, key in sorted(keys):
        for path in expand_legacy({key: {"lookahead": 3}}) if key == "env_overrides" else [key]:
            resolve_key(path, cfg)  # raises on an unknown key
            if "." not in path:  # an old flat key: another method's run skips it (dotted ones are refused)
                resolve_key(path, make_config("paper", method="pianomime"))


def test_every_train_flag_in_the_docs_still_parses():
    from apr_learning.rl.train_cli import train_parser

    known = {s for a in train_parser()._actions for s in a.option_strings}
    found = set()
    for path, text in doc_texts().items():
        lines = text.replace("\\\n", " ").splitlines()
        for line in lines:
            if "apr_learning.train" not in line or "apr_learning.training" in line:
                continue
            tail = line.split("apr_learning.train", 1)[1]
            try:
                tokens = shlex.split(tail.split("`")[0])
            except ValueError:
                tokens = tail.split()
            found |= {
                (path.name, t.split("=")[0]) for t in tokens if re.fullmatch(r"--[a-z][\w.-]*(=.*)?", t)
            }
    assert len(found) >= 10
    unknown = sorted(f"{where}: {flag}" for where, flag in found if flag not in known)
    assert not unknown, unknown


@pytest.mark.parametrize("old", ["num_iterations=1", "eval_every=1", "env_overrides={lookahead: 3}"])
def test_old_set_spellings_name_the_new_key(old, capsys):
    from apr_learning.rl.config import config_from_values
    from apr_learning.rl.train_cli import parse_set

    cfg = config_from_values("smoke", {"method": "task", **parse_set([old])})
    out = capsys.readouterr().out
    assert "is now" in out and "the old key still works" in out
    assert (
        cfg.env.lookahead == 3
        if old.startswith("env_overrides")
        else cfg.eval.every == 1 or cfg.ppo.num_iterations == 1
    )
