"""Generation config: defaults, strict YAML merge, clear errors."""

from __future__ import annotations

import pytest

from momagen.errors import SpecError, UnknownNameError
from momagen.tamp.config import GenerationConfig, load_config
from momagen.taskspec.task import load_task


def test_defaults_and_merge(tmp_path):
    assert load_config(None) == GenerationConfig()
    path = tmp_path / "gen.yaml"
    path.write_text("base_candidates: 50\nvisibility_threshold: 1\n")
    cfg = load_config(path, {"replay_audit": 0})
    assert cfg.base_candidates == 50 and cfg.visibility_threshold == 1.0 and cfg.replay_audit == 0.0
    assert GenerationConfig(**cfg.to_dict()) == cfg


@pytest.mark.parametrize("text, field, words", [
    ("base_candidate: 5\n", "base_candidate", "valid ones are"),
    ("base_candidates: many\n", "base_candidates", "expected a int"),
    ("arm_speed: -1\n", "arm_speed", "non-negative"),
    ("replay_audit: all\n", "replay_audit", "expected a float"),
    ("replay_audit: 1.5\n", "replay_audit", "at most 1.0"),
    ("grasp_mode: magic\n", "grasp_mode", "must be one of physical, assisted"),
    ("backend: mujoco\n", "backend", "valid backends are: pybullet, sapien"),
])
def test_bad_config_names_the_field(tmp_path, text, field, words):
    path = tmp_path / "gen.yaml"
    path.write_text(text)
    with pytest.raises(SpecError) as err:
        load_config(path)
    assert err.value.field == field and words in str(err.value) and str(path) in str(err.value)


def test_missing_config_file(tmp_path):
    with pytest.raises(SpecError, match="does not exist"):
        load_config(tmp_path / "none.yaml")


def test_grasp_mode_is_the_tasks_unless_the_config_says_otherwise():
    assert load_task("pick_cup").backend_config(**GenerationConfig().backend_overrides()).grasp_mode == "physical"
    assert load_task("clean_frying_pan").backend_config(**GenerationConfig().backend_overrides()).grasp_mode == "assisted"
    forced = GenerationConfig(grasp_mode="assisted").backend_overrides()
    assert load_task("pick_cup").backend_config(**forced).grasp_mode == "assisted"


def test_backend_comes_from_the_flag_then_the_config_then_pybullet(tmp_path):
    assert load_config(None).backend_name() == "pybullet"
    path = tmp_path / "gen.yaml"
    path.write_text("backend: sapien\n")
    cfg = load_config(path)
    assert cfg.backend_name() == "sapien" and cfg.backend_name(None) == "sapien"
    assert cfg.backend_name("pybullet") == "pybullet"
    with pytest.raises(UnknownNameError, match="valid backends are: pybullet, sapien"):
        cfg.backend_name("mujoco")
