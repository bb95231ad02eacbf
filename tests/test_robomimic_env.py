"""MomagenEnv (robomimic's EnvBase) on pick_cup's source demo, and robomimic's training loop with rollouts in it.

Needs the ``learn`` extra (robomimic); without it the module is skipped.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

pytest.importorskip("robomimic")

import robomimic.utils.env_utils as EnvUtils  # noqa: E402

from momagen.errors import MomagenError  # noqa: E402
from momagen.export.robomimic import complete_for_robomimic  # noqa: E402
from momagen.io.demos import OBS_KEYS  # noqa: E402
from momagen.learn.robomimic_env import ENV_TYPE, MomagenEnv, env_meta_from_dataset, register  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SOURCE = REPO / "tasks" / "pick_cup" / "source_demo.hdf5"
POSITION_KEYS = ("joint_pos", "base_pose", "left_eef_pose", "right_eef_pose", "gripper_width")


@pytest.fixture(scope="module")
def recorded() -> dict:
    with h5py.File(SOURCE, "r") as f:
        g = f["data/demo_0"]
        return {"env_meta": json.loads(f["data"].attrs["env_args"]), "states": g["states"][()],
                "scene": g.attrs["scene"], "actions": g["actions"][()],
                "obs": {k: g["obs"][k][()] for k in OBS_KEYS}}


@pytest.fixture(scope="module")
def env(recorded: dict) -> MomagenEnv:
    meta = recorded["env_meta"]
    assert meta["type"] == ENV_TYPE
    e = MomagenEnv(env_name=meta["env_name"], **meta["env_kwargs"])
    yield e
    e.close()


@pytest.mark.parametrize("step", [0, 100, 300, 500, 653])
def test_reset_to_observes_the_recorded_row(env: MomagenEnv, recorded: dict, step: int):
    obs = env.reset_to({"states": recorded["states"][step], "scene": recorded["scene"]})
    row = {k: v[step] for k, v in recorded["obs"].items()}
    assert set(obs) == set(OBS_KEYS)
    for key in POSITION_KEYS:
        np.testing.assert_allclose(obs[key], row[key], atol=1e-9, err_msg=key)
    for key in OBS_KEYS:  # velocities too: the robot is restored with the row's joint velocities
        np.testing.assert_allclose(obs[key], row[key], atol=1e-9, err_msg=key)
    if step in (100, 300):  # moving there: the velocities are the recorded ones, not zero
        assert np.abs(obs["joint_vel"]).max() > 1e-3
    np.testing.assert_allclose(env.get_state()["states"][:23], recorded["states"][step][:23], atol=1e-9)


def test_recorded_actions_from_state_0_succeed(env: MomagenEnv, recorded: dict):
    env.reset_to({"states": recorded["states"][0], "scene": recorded["scene"]})
    assert env.is_success() == {"task": False}
    rewards, dones = [], []
    for action in recorded["actions"]:
        _, reward, done, info = env.step(action)
        rewards.append(reward)
        dones.append(done)
    assert env.is_success()["task"], info["reason"]
    assert rewards[-1] == 1.0 and dones[-1] and rewards[0] == 0.0


def test_reset_samples_seeded_scenes(env: MomagenEnv):
    a = MomagenEnv(**{"env_name": "pick_cup:D1", **env.serialize()["env_kwargs"]})
    b = MomagenEnv(**{"env_name": "pick_cup:D1", **env.serialize()["env_kwargs"]})
    try:
        first_a, first_b = a.reset(), b.reset()
        cup_a = a.get_state()["states"][-7:]
        np.testing.assert_array_equal(cup_a, b.get_state()["states"][-7:])
        a.reset()
        assert not np.allclose(a.get_state()["states"][-7:], cup_a), "a second reset drew the same scene"
        np.testing.assert_array_equal(first_a["joint_pos"], first_b["joint_pos"])
        assert a.render(height=32, width=32).shape == (32, 32, 3)
        assert a.action_dimension == 21 and a.name == "pick_cup:D1" and a.type == ENV_TYPE
    finally:
        a.close()
        b.close()


def test_bad_state_and_unknown_level_are_user_errors(env: MomagenEnv, recorded: dict):
    with pytest.raises(MomagenError, match="has 53 values"):
        env.reset_to({"states": recorded["states"][0][:-1], "scene": recorded["scene"]})
    with pytest.raises(MomagenError, match="unknown level 'D9'"):
        MomagenEnv(env_name="pick_cup:D9", **recorded["env_meta"]["env_kwargs"])


def test_env_meta_from_dataset_adds_the_level_and_image_size(tmp_path: Path):
    copy = tmp_path / "d1.hdf5"
    shutil.copyfile(SOURCE, copy)
    with h5py.File(copy, "r+") as f:
        f["data"].attrs["level"] = "D1"
        f["data"].attrs["render_obs"] = json.dumps({"size": 96})
    kwargs = env_meta_from_dataset(copy)["env_kwargs"]
    assert kwargs["level"] == "D1" and kwargs["image_size"] == 96
    assert "level" not in env_meta_from_dataset(SOURCE)["env_kwargs"]  # "source" is no randomisation level


def test_register_makes_robomimic_build_the_env(recorded: dict):
    import robomimic.utils.file_utils as FileUtils

    register()
    register()  # idempotent
    assert EnvUtils.get_env_class(env_meta=recorded["env_meta"]) is MomagenEnv
    assert FileUtils.get_env_metadata_from_dataset(str(SOURCE)) == recorded["env_meta"]
    with pytest.raises(Exception, match="should never reach"):  # robomimic's own types still go to robomimic
        EnvUtils.get_env_class(env_type=99)
    env = EnvUtils.create_env_from_metadata(env_meta=recorded["env_meta"])
    try:
        assert env.serialize()["env_kwargs"]["task"] == "pick_cup"
    finally:
        env.close()


def bc_config(tmp_path: Path, dataset: Path, low_dim: list[str], rgb: list[str]) -> Path:
    """A robomimic BC config JSON: one epoch of 5 steps, then one 30-step rollout, on the CPU."""
    from robomimic.config import config_factory

    config = config_factory("bc")
    with config.values_unlocked():
        config.train.data = str(dataset)
        config.train.output_dir = str(tmp_path / "trained")
        config.train.num_epochs = 1
        config.train.batch_size = 16
        config.train.cuda = False
        config.observation.modalities.obs.low_dim = low_dim
        config.observation.modalities.obs.rgb = rgb
        config.experiment.name = "test"
        config.experiment.epoch_every_n_steps = 5
        config.experiment.validate = False
        config.experiment.save.enabled = False
        config.experiment.render_video = False
        config.experiment.logging.terminal_output_to_txt = False  # robomimic would take over sys.stdout
        config.experiment.logging.log_tb = False
        config.experiment.rollout.enabled = True
        config.experiment.rollout.n = 1
        config.experiment.rollout.horizon = 30
        config.experiment.rollout.rate = 1
    path = tmp_path / "bc.json"
    path.write_text(json.dumps(config, indent=2))
    return path


def train_and_read_rollout(config: Path) -> dict:
    """Run ``python -m momagen.learn.train_robomimic``; the rollout results it printed."""
    out = subprocess.run([sys.executable, "-m", "momagen.learn.train_robomimic", "--config", str(config)], cwd=REPO,
                         capture_output=True, text=True, timeout=600)
    log = out.stdout + out.stderr
    assert out.returncode == 0, log[-3000:]
    assert "Train Epoch 1" in log, log[-3000:]
    assert "Epoch 1 Rollouts took" in log and "Env: pick_cup" in log, log[-3000:]
    return json.loads(log.split("Env: pick_cup", 1)[1].split("\n}", 1)[0] + "\n}")


def test_robomimic_trains_one_epoch_with_a_rollout(tmp_path: Path):
    dataset = tmp_path / "pick_cup.hdf5"
    complete_for_robomimic(SOURCE, dataset, valid_fraction=0.0)
    rollout = train_and_read_rollout(bc_config(tmp_path, dataset, list(OBS_KEYS), []))
    assert rollout["Horizon"] == 30 and rollout["Success_Rate"] == 0.0


@pytest.mark.slow
def test_robomimic_trains_on_rendered_images_with_a_rollout(tmp_path: Path):
    """eyes_rgb rendered at 64 px: the env renders its rollout images at the dataset's size (~45 s)."""
    from momagen.obs import RenderSettings, render_dataset

    rendered, dataset = tmp_path / "rendered.hdf5", tmp_path / "pick_cup_rgb.hdf5"
    render_dataset(SOURCE, rendered, RenderSettings(cameras=("eyes",), size=64, depth=False, seg=False),
                   progress=False)
    complete_for_robomimic(rendered, dataset, valid_fraction=0.0)
    meta = env_meta_from_dataset(dataset)
    assert meta["env_kwargs"]["image_size"] == 64 and "level" not in meta["env_kwargs"]  # a source demo: no level
    rollout = train_and_read_rollout(bc_config(tmp_path, dataset, ["proprio"], ["eyes_rgb"]))
    assert rollout["Horizon"] == 30
