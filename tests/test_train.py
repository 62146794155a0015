"""Trainer: config (presets, YAML round trip, validation), baseline reward, and real training runs."""

import math

import numpy as np
import pytest
from apr_learning.baselines import fingertip_tracking_reward, gaussian_tolerance
from apr_learning.config import ConfigError, TrainConfig, load_config, make_config, save_config

# ---- config ------------------------------------------------------------------------------------------


def test_paper_defaults():
    c = TrainConfig()
    assert c.hidden_sizes == (1024, 256) and c.disc_hidden_sizes == (1024, 256)
    assert (c.num_envs, c.num_steps, c.num_iterations) == (24, 512, 2000)
    assert (c.learning_rate, c.lr_decay, c.clip_coef, c.residual_scale) == (3e-4, 0.999, 0.2, 0.03)
    # every field is documented (attribute docstrings in the source)
    import inspect

    import apr_learning.config as mod

    src = inspect.getsource(mod.TrainConfig)
    for name in TrainConfig.__dataclass_fields__:
        line = next(ln for ln in src.splitlines() if ln.strip().startswith(f"{name}:"))
        after = src.split(line, 1)[1].lstrip()
        assert after.startswith('"""'), f"{name} has no docstring"


def test_yaml_round_trip(tmp_path):
    c = make_config("smoke", song="twinkle", method="task", seed=7)
    save_config(c, tmp_path)
    back = load_config(tmp_path)
    assert back == c and back.hidden_sizes == (64, 64) and back.preset == "smoke"


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"method": "dagger"}, "method 'dagger' unknown"),
        ({"method": "apr"}, "needs a reference"),
        ({"method": "task", "num_minibatches": 3}, "divisible"),
        ({"method": "task", "gamma": 1.5}, "gamma"),
        ({"method": "task", "nonsense": 1}, "bad config override"),
    ],
)
def test_bad_config_values_are_named(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        make_config("smoke", **kwargs)


def test_unknown_yaml_key_and_missing_run(tmp_path):
    (tmp_path / "config.yaml").write_text("song: x\nlernin_rate: 1\n")
    with pytest.raises(ConfigError, match="lernin_rate"):
        load_config(tmp_path)
    with pytest.raises(ConfigError, match="no config.yaml"):
        load_config(tmp_path / "nope")


def test_workers_default_to_all_cores_capped_by_envs():
    import os

    assert make_config("paper", method="task").workers == min(os.cpu_count() or 1, 24)
    assert make_config("smoke", method="task", num_workers=8).workers == 2


# ---- PianoMime tracking reward ------------------------------------------------------------------------


def test_gaussian_tolerance_values():
    assert gaussian_tolerance(np.array([0.0, 0.01]), 0.01, 0.05).tolist() == [1.0, 1.0]
    assert gaussian_tolerance(np.array([0.06]), 0.01, 0.05)[0] == pytest.approx(0.1)
    x = np.linspace(0.01, 0.3, 50)
    assert np.all(np.diff(gaussian_tolerance(x, 0.01, 0.05)) <= 0)
    with pytest.raises(ValueError, match="margin"):
        gaussian_tolerance(x, 0.0, 0.0)


def test_tracking_reward_xy_only_and_nan_targets():
    demo = np.zeros((3, 2, 5, 3))
    tips = np.zeros((3, 2, 5, 3))
    tips[1, ..., 2] = 0.5  # z offset only: ignored without use_z
    tips[2, 0, 0, 0] = 0.06  # one finger one margin past the bound in x
    r = fingertip_tracking_reward(tips, demo, bound=0.0, margin=0.06)
    assert r[0] == pytest.approx(1.0) and r[1] == pytest.approx(1.0)
    assert r[2] == pytest.approx((9 + 0.1) / 10)
    assert fingertip_tracking_reward(tips, demo, 0.0, 0.06, use_z=True)[1] < 0.01
    demo[0, 1] = math.nan  # right hand has no target: averaged over the left only
    assert fingertip_tracking_reward(tips, demo, 0.0, 0.06)[0] == pytest.approx(1.0)
    with pytest.raises(ValueError, match=r"\(\.\.\., 2, 5, 3\)"):
        fingertip_tracking_reward(np.zeros((2, 5, 2)), np.zeros((2, 5, 2)), 0.0, 0.1)
