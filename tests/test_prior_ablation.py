"""``python -m apr_learning.eval.prior_ablation``: real episodes of the IK prior under named options."""

from __future__ import annotations

import json

import pytest
from apr_learning.eval import prior_ablation
from apr_sim.world.env_model import PhysicsConfig


def test_every_named_option_builds_its_world_and_unknown_ones_are_refused():
    for name in prior_ablation.OPTION_NOTES:
        assert prior_ablation.option_config(name).residual_mode == "ctrl_range"
    assert prior_ablation.option_config("default").physics == PhysicsConfig()
    assert prior_ablation.option_config("wide_slides").physics.forearm_slides == "wide"
    assert prior_ablation.option_config("shipped_before").physics.forearm_slides == "wide"
    with pytest.raises(ValueError, match="unknown option 'wide'"):
        prior_ablation.option_config("wide")


def test_the_slide_option_changes_the_episode_and_the_table_says_so(pianomime_dir, tmp_path, capsys):
    out = tmp_path / "ablation.md"
    argv = ["--song", "stan", "--songs-dir", str(pianomime_dir), "--option", "default"]
    assert prior_ablation.main([*argv, "--option", "wide_slides", "--out", str(out)]) == 0
    rows = {r["option"]: r for r in json.loads(out.with_suffix(".json").read_text())["rows"]}
    assert set(rows) == {"default", "wide_slides"}
    for r in rows.values():
        assert 0.0 < r["f1"] < 1.0 and r["cpsi"] > 0 and r["bse"] > 0 and r["fac"] > 0
    # The slides move the hands: the two worlds do not play the same episode.
    # tol[any-x86]: the worlds' BSE differ by ~0.1 (round-off moves it as much): fails by coincidence only
    assert abs(rows["default"]["bse"] - rows["wide_slides"]["bse"]) > 1e-3
    text = out.read_text()
    assert "| `Stan_1` | wide_slides |" in text and "forearm_slides='wide'" in text
