"""apr_learning.rl.train's command line, generated from TrainConfig's types: every leaf a flag, a --set
key and a --config key, typed and checked, with help for each; precedence preset < --config < flags <
--set; the flat keys of earlier versions accepted with a note naming the new key."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml
from apr_learning.rl.config import (
    PRESETS,
    ConfigError,
    TrainConfig,
    config_from_values,
    load_config,
    make_config,
    read_config_file,
    save_config,
)
from apr_learning.rl.config_tree import Text
from apr_learning.rl.train_cli import cli_leaves, config_help, flag_of, parse_args, parse_set, train_parser


def smoke_task(values):
    return config_from_values("smoke", {"method": "task", "song": "twinkle", **values})


def test_every_flag_and_every_key_has_help():
    res = subprocess.run([sys.executable, "-m", "apr_learning.train", "-h"], capture_output=True, text=True,
                         timeout=60)  # fmt: skip
    assert res.returncode == 0
    for action in train_parser()._actions:
        assert action.help, f"{action.option_strings} has no help text"
        assert action.option_strings[0] in res.stdout
    leaves = cli_leaves()
    assert {"ppo.num_envs", "policy.hidden_sizes", "apr.w_style", "pianomime.w_track", "env.lookahead",
            "env.physics.distal_coupling", "eval.every", "run.device", "song"} <= set(leaves)  # fmt: skip
    for path, leaf in leaves.items():
        assert leaf.doc, f"{path} has no docstring"
        assert f"  {path} (" in res.stdout, f"{path} missing from --help"
        assert flag_of(path) in res.stdout
    assert config_help().startswith("TrainConfig keys")


def test_set_values_are_typed_by_their_field_and_bad_ones_named():
    cfg = smoke_task(parse_set(["ppo.num_envs=8", "policy.hidden_sizes=[256, 128]", "ppo.target_kl=0.02",
                                "ppo.norm_adv=false", "env.lookahead=5", "reference=",
                                "ppo.learning_rate=1e-4",
                                "ppo.gamma=1", "song=yes"]))  # fmt: skip
    assert (cfg.ppo.num_envs, cfg.policy.hidden_sizes, cfg.ppo.target_kl) == (8, (256, 128), 0.02)
    assert (cfg.ppo.norm_adv, cfg.env.lookahead, cfg.reference) == (False, 5, None)
    assert cfg.ppo.learning_rate == 1e-4 and isinstance(cfg.ppo.gamma, float) and cfg.ppo.gamma == 1.0
    assert cfg.song == "yes"  # a string field keeps the text (YAML would make it a bool)
    with pytest.raises(ConfigError, match="unknown config key 'ppo.num_env'.*ppo.num_envs"):
        smoke_task(parse_set(["ppo.num_env=8"]))
    with pytest.raises(ConfigError, match="ppo.num_envs wants int"):
        smoke_task(parse_set(["ppo.num_envs=2.5"]))
    with pytest.raises(ConfigError, match="ppo.norm_adv wants bool"):
        smoke_task(parse_set(["ppo.norm_adv=3"]))
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_set(["ppo.num_envs"])
    with pytest.raises(ConfigError, match="num_envs must be >= 1"):
        smoke_task({"ppo.num_envs": 0})
    with pytest.raises(ConfigError, match="run.device.*unknown; use one of auto, cpu, cuda"):
        smoke_task(parse_set(["run.device=tpu"]))
    with pytest.raises(ConfigError, match="EnvConfig.ik_loop"):
        smoke_task(parse_set(["env.ik_loop=sideways"]))
    with pytest.raises(ConfigError, match="a setting of method 'apr'"):
        smoke_task(parse_set(["apr.w_style=1"]))


def test_old_flat_keys_still_work_and_name_the_new_key(capsys):
    """Every --set key the docs used before the tree: the same values, with a note."""
    old = ["num_envs=8", "hidden_sizes=[256, 128]", "eval_every=2", "residual_scale=0.05",
           "env_overrides={lookahead: 5, physics: {distal_coupling: true}}", "num_workers=1",
           "w_track=2", "w_style=0.3"]  # fmt: skip
    cfg = config_from_values("smoke", {"method": "pianomime", "song": "twinkle", **parse_set(old)})
    assert (cfg.ppo.num_envs, cfg.policy.hidden_sizes, cfg.eval.every) == (8, (256, 128), 2)
    assert (cfg.env.residual_scale, cfg.env.lookahead, cfg.env.physics.distal_coupling) == (0.05, 5, True)
    assert cfg.run.num_workers == 1 and cfg.method_settings.w_track == 2.0  # w_style: APR's, skipped
    out = capsys.readouterr().out
    assert "'num_envs' is now 'ppo.num_envs'" in out and "'eval_every' is now 'eval.every'" in out


def test_config_file_and_precedence(tmp_path):
    base = make_config("cpu", method="pianomime", song="c_major_scale", seed=4)
    save_config(base, tmp_path / "other_run")  # another run's config.yaml is a valid --config
    data = read_config_file(tmp_path / "other_run" / "config.yaml")
    assert data["policy"]["hidden_sizes"] == [256, 128] and data["seed"] == 4
    assert data["pianomime"]["w_track"] == 1.0 and "apr" not in data  # only the run's method's settings
    (tmp_path / "bad.yaml").write_text("[1, 2]")
    with pytest.raises(ConfigError, match="mapping"):
        read_config_file(tmp_path / "bad.yaml")
    with pytest.raises(ConfigError, match="not found"):
        read_config_file(tmp_path / "missing.yaml")
    assert parse_args(["--config", "x.yaml", "--set", "a=1", "--set", "b=2"]).set == ["a=1", "b=2"]
    args = parse_args(
        ["--ppo.learning-rate", "1e-4", "--num-envs", "3", "--env.physics.distal-coupling", "true"]
    )
    got = {k: v for k, v in vars(args).items() if k.startswith("leaf:") and v is not None}
    assert got == {"leaf:ppo.learning_rate": "1e-4", "leaf:ppo.num_envs": "3",
                   "leaf:env.physics.distal_coupling": "true"}  # fmt: skip
    assert all(isinstance(v, Text) for v in got.values())


def test_presets_are_configs():
    assert set(PRESETS) == {"paper", "cpu", "demo", "gpu", "smoke"}
    assert PRESETS["paper"] == TrainConfig()  # the paper's values are the defaults
    smoke = make_config("smoke", method="apr", reference="r.npz")
    assert smoke.ppo.num_envs == 2 and smoke.method_settings.disc_hidden_sizes == (64, 32)
    assert make_config("cpu", method="apr", reference="r.npz").method_settings.replay_size == 20_000
    assert make_config("gpu", method="task").run.env_backend == "warp"


def test_train_runs_from_config_flags_and_set(tmp_path):
    """A real (1-iteration) run: preset from the file, a flag over the file, --set over both."""
    cfg_file = tmp_path / "run.yaml"
    cfg_file.write_text(yaml.safe_dump({"preset": "smoke", "song": "c_major_scale", "method": "task",
                                        "ppo": {"num_steps": 16, "num_envs": 4}, "seed": 9}))  # fmt: skip
    run = tmp_path / "run"
    res = subprocess.run(
        [sys.executable, "-m", "apr_learning.train", "--config", str(cfg_file), "--num-envs", "2",
         "--set", "ppo.num_iterations=1", "--set", "ppo.num_envs=3", "--ppo.num-minibatches", "3",
         "--set", "policy.hidden_sizes=[16, 16]", "--out", str(run), "--no-progress", "--num-workers", "1"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    cfg = load_config(run)
    assert (cfg.preset, cfg.song, cfg.method, cfg.seed, cfg.ppo.num_steps) == (
        "smoke",
        "c_major_scale",
        "task",
        9,
        16,
    )
    assert cfg.ppo.num_envs == 3 and cfg.policy.hidden_sizes == (16, 16) and cfg.ppo.num_iterations == 1
    assert cfg.ppo.update_epochs == 2  # the smoke preset's value, from the file's preset
    bad = subprocess.run([sys.executable, "-m", "apr_learning.train", "--config", str(cfg_file), "--set",
                          "nope=1", "--out", str(tmp_path / "r2")], capture_output=True, text=True,
                         timeout=60)  # fmt: skip
    assert bad.returncode != 0 and "unknown config key 'nope'" in bad.stderr
