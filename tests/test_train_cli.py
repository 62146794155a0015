"""apr_learning.rl.train's command line: every TrainConfig field by --set / --config, typed and checked,
with help text for every flag and every field; precedence preset < --config < flags < --set."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest
import yaml
from apr_learning.rl.config import ConfigError, TrainConfig, load_config, make_config, save_config
from apr_learning.rl.train import parse_args
from apr_learning.rl.train_cli import (
    apply,
    coerce,
    config_help,
    field_docs,
    load_config_file,
    parse_set,
    train_parser,
)


def test_every_flag_and_every_field_has_help():
    res = subprocess.run([sys.executable, "-m", "apr_learning.train", "-h"], capture_output=True, text=True,
                         timeout=60)  # fmt: skip
    assert res.returncode == 0
    parser = train_parser()
    for action in parser._actions:
        assert action.help, f"{action.option_strings} has no help text"
        assert action.option_strings[0] in res.stdout
    docs = field_docs()
    for f in dataclasses.fields(TrainConfig):
        assert docs.get(f.name), f"{f.name} has no docstring"
        assert f"  {f.name} (default " in res.stdout, f"{f.name} missing from --help"
    assert config_help().startswith("TrainConfig fields")


def test_set_values_are_typed_and_bad_ones_named():
    items = ["num_envs=8", "hidden_sizes=[256, 128]", "target_kl=0.02", "norm_adv=false",
             "env_overrides={lookahead: 5}", "reference=", "learning_rate=1e-4", "gamma=1"]  # fmt: skip
    got = parse_set(items)
    assert got == {"num_envs": 8, "hidden_sizes": (256, 128), "target_kl": 0.02, "norm_adv": False,
                   "env_overrides": {"lookahead": 5}, "reference": None, "learning_rate": 1e-4,
                   "gamma": 1.0}  # fmt: skip
    assert isinstance(got["gamma"], float)
    with pytest.raises(ConfigError, match="unknown config key 'num_env'.*num_envs"):
        parse_set(["num_env=8"])
    with pytest.raises(ConfigError, match="num_envs wants int"):
        parse_set(["num_envs=2.5"])
    with pytest.raises(ConfigError, match="norm_adv wants bool"):
        parse_set(["norm_adv=3"])
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_set(["num_envs"])
    with pytest.raises(ConfigError, match="num_envs must be >= 1"):
        apply(make_config("smoke", method="task"), {"num_envs": 0})
    assert coerce("target_kl", None) is None


def test_config_file_and_precedence(tmp_path):
    base = make_config("cpu", method="pianomime", song="c_major_scale", seed=4)
    save_config(base, tmp_path / "other_run")  # another run's config.yaml is a valid --config
    values = load_config_file(tmp_path / "other_run" / "config.yaml")
    assert values["hidden_sizes"] == (256, 128) and values["seed"] == 4
    (tmp_path / "bad.yaml").write_text("[1, 2]")
    with pytest.raises(ConfigError, match="mapping"):
        load_config_file(tmp_path / "bad.yaml")
    with pytest.raises(ConfigError, match="not found"):
        load_config_file(tmp_path / "missing.yaml")
    assert parse_args(["--config", "x.yaml", "--set", "a=1", "--set", "b=2"]).set == ["a=1", "b=2"]


def test_train_runs_from_config_flags_and_set(tmp_path):
    """A real (1-iteration) run: preset from the file, a flag over the file, --set over both."""
    cfg_file = tmp_path / "run.yaml"
    cfg_file.write_text(yaml.safe_dump({"preset": "smoke", "song": "c_major_scale", "method": "task",
                                        "num_steps": 16, "num_envs": 4, "seed": 9}))  # fmt: skip
    run = tmp_path / "run"
    res = subprocess.run(
        [sys.executable, "-m", "apr_learning.train", "--config", str(cfg_file), "--num-envs", "2",
         "--set", "num_iterations=1", "--set", "num_envs=3", "--set", "num_minibatches=3",
         "--set", "hidden_sizes=[16, 16]", "--out", str(run), "--no-progress", "--num-workers", "1"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    cfg = load_config(run)
    assert (cfg.preset, cfg.song, cfg.method, cfg.seed, cfg.num_steps) == (
        "smoke",
        "c_major_scale",
        "task",
        9,
        16,
    )
    assert cfg.num_envs == 3 and cfg.hidden_sizes == (16, 16) and cfg.num_iterations == 1
    assert cfg.update_epochs == 2  # the smoke preset's value, from the file's preset
    bad = subprocess.run([sys.executable, "-m", "apr_learning.train", "--config", str(cfg_file), "--set",
                          "nope=1", "--out", str(tmp_path / "r2")], capture_output=True, text=True,
                         timeout=60)  # fmt: skip
    assert bad.returncode != 0 and "unknown config key 'nope'" in bad.stderr
