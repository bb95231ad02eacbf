"""A momagen task as a robomimic environment (:class:`MomagenEnv`, robomimic 0.3.0's ``EnvBase``).

robomimic builds the environment of a dataset from the ``env_args`` attribute of its ``data``
group (:meth:`momagen.io.demos.DatasetInfo.env_args`)::

    {"env_name": "pick_cup", "type": "momagen", "env_version": "momagen-demo-1",
     "env_kwargs": {"task", "task_path", "robot", "backend", "backend_config", "control_hz"}}

robomimic 0.3.0 only knows env types 1-3 (robosuite, gym, iGibson-MoMaRT) and picks the class in
``robomimic.utils.env_utils.get_env_class``. :func:`register` replaces that module attribute, in
the calling process only, by a function that returns :class:`MomagenEnv` for ``type == "momagen"``
and defers to robomimic's own function otherwise. Every robomimic path that builds an env from
metadata (``create_env_from_metadata``, ``create_env_for_data_processing``, ``env_from_checkpoint``)
looks the function up in that module when it runs, so nothing inside robomimic is edited. It also
wraps ``robomimic.utils.file_utils.get_env_metadata_from_dataset`` (looked up the same way by
``scripts/train.py``) to add what ``env_args`` does not say but the env must match: the dataset's
randomisation level and the size its images were rendered at (:func:`env_meta_from_dataset`); the
checkpoints robomimic saves keep that env_meta. ``python -m momagen.learn.train_robomimic``
registers and then runs robomimic's ``train``.

The environment:

* ``env_name`` is the task name, optionally ``<task>:<level>`` (``pick_cup:D2``) to roll out at
  another randomisation level than ``env_kwargs["level"]`` (default: the dataset's level, D0 for a
  source demo): robomimic's ``experiment.env`` and ``experiment.additional_envs`` then evaluate a
  policy at several levels.
* :meth:`reset` samples a new scene of the task at that level, attempt ``i`` of this env drawn from
  ``numpy.random.default_rng([seed, i])`` like ``momagen.search`` does, settles it and loads it.
* :meth:`reset_to` takes ``{"states": row}`` (a row of a demo's ``states``, laid out by
  :func:`momagen.io.demos.state_layout`) and optionally ``"scene"`` (the demo's ``scene``
  attribute, as JSON or dict: robomimic's ``model``); with a scene it loads that scene first, which
  is also the episode start the success predicate measures from. The robot and the recorded objects
  are teleported to the row, the robot with the row's joint velocities (objects at rest: a state
  row holds no object velocities).
* Observations are :meth:`momagen.io.demos.StepRecorder.observe` (the function the dataset writer
  records with) under the dataset's ``obs/`` keys, plus, with ``use_image_obs``, camera images
  ``<camera>_rgb`` / ``_depth`` / ``_seg`` rendered by the backend the way
  ``python -m momagen.render_obs`` renders them (``image_size`` px square: the dataset's). Which
  camera keys: ``image_keys``, else those robomimic's ``ObsUtils`` was configured with. Point
  clouds are not produced (robomimic 0.3.0 has no point-cloud modality).
* :meth:`step` applies one 21-D action for one control step, updates the task's success predicate
  and returns reward 1.0 and ``done`` once it holds (the datasets' sparse rewards and dones).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from copy import deepcopy
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import robomimic.utils.env_utils as EnvUtils
import robomimic.utils.file_utils as FileUtils
import robomimic.utils.obs_utils as ObsUtils
from robomimic.envs.env_base import EnvBase

from momagen.errors import MomagenError, UnknownNameError
from momagen.io.demos import (
    FORMAT,
    OBS_KEYS,
    Frames,
    StepRecorder,
    T_from_pose7,
    scene_from_data,
    scene_to_dict,
    split_state,
    state_layout,
)
from momagen.sim_backends import ActionError, BackendConfig, SimBackend, make_backend
from momagen.taskspec.levels import LEVELS
from momagen.taskspec.predicates import SuccessChecker, make_checker
from momagen.taskspec.randomize import sample_scene
from momagen.taskspec.task import TaskSpec, load_task

ENV_TYPE = "momagen"
"""``env_args["type"]`` of momagen datasets."""
IMAGE_KINDS = ("rgb", "depth", "seg")


def frames_to_obs(frames: Frames, row: int = 0) -> dict[str, np.ndarray]:
    """Row ``row`` of ``frames`` under the dataset's ``obs/`` keys (the layout of ``momagen.io.demos``)."""
    obs = {"joint_pos": frames.q[row], "joint_vel": frames.qd[row], "base_pose": frames.base_pose[row],
           "left_eef_pose": frames.eef_pose[row, 0], "right_eef_pose": frames.eef_pose[row, 1],
           "gripper_width": frames.gripper_width[row], "proprio": frames.proprio[row]}
    assert tuple(obs) == OBS_KEYS, "frames_to_obs is out of step with momagen.io.demos.OBS_KEYS"
    return {k: np.array(v, dtype=float) for k, v in obs.items()}


def split_env_name(env_name: str) -> tuple[str, str | None]:
    """``"pick_cup:D1"`` -> ``("pick_cup", "D1")``; ``"pick_cup"`` -> ``("pick_cup", None)``."""
    task, _, level = env_name.partition(":")
    return task, (level or None)


class MomagenEnv(EnvBase):
    """One task in one simulator backend, behind robomimic's ``EnvBase`` (see the module docstring)."""

    def __init__(self, env_name: str, render: bool = False, render_offscreen: bool = False,
                 use_image_obs: bool = False, postprocess_visual_obs: bool = True, *, task: str | None = None,
                 task_path: str = "", robot: str | None = None, backend: str = "pybullet",
                 backend_config: dict[str, Any] | None = None, control_hz: float | None = None, level: str = "D0",
                 seed: int = 0, image_keys: Sequence[str] | None = None, image_size: int = 128) -> None:
        if render:
            raise MomagenError("MomagenEnv renders off-screen only (render_offscreen / render(mode='rgb_array'))")
        task_name, name_level = split_env_name(env_name)
        self._task: TaskSpec = _load_task(task_name, task_path)
        if robot is not None and robot != self._task.robot.name:
            raise MomagenError(f"env_kwargs name robot '{robot}' but task {self._task.name} uses "
                               f"'{self._task.robot.name}'")
        self._level = name_level or level
        if self._level not in LEVELS:
            raise UnknownNameError("level", self._level, LEVELS)
        config = BackendConfig.from_recorded(dict(backend_config or {}), where=f"env_meta of {env_name}: backend_config")
        if control_hz is not None and abs(float(control_hz) - config.control_hz) > 1e-9:
            raise MomagenError(f"env_kwargs control_hz {control_hz} differs from backend_config's {config.control_hz}")
        self._env_name = env_name
        self._init_kwargs = {"task": task, "task_path": task_path, "robot": robot, "backend": backend,
                             "backend_config": dict(backend_config or {}), "control_hz": control_hz, "level": level,
                             "seed": seed, "image_keys": None if image_keys is None else list(image_keys),
                             "image_size": image_size}
        self._seed = int(seed)
        self._episode = 0
        self._image_size = int(image_size)
        self._postprocess_visual_obs = postprocess_visual_obs
        self._image_keys = self._choose_image_keys(image_keys, use_image_obs)
        self._backend: SimBackend = make_backend(backend, self._task.robot, config)
        self._checker: SuccessChecker = make_checker(self._task)
        self._recorder: StepRecorder | None = None
        self._initial_scene: dict[str, Any] | None = None
        self._success = False

    # ---------------------------------------------------------------- episodes
    def reset(self) -> dict[str, np.ndarray]:
        """A new scene of the task at the env's level (the next seeded sample) and its observation."""
        rng = np.random.default_rng([self._seed, self._episode])
        self._episode += 1
        sample = sample_scene(self._task, self._level, rng, backend=self._backend)
        self._load(scene_to_dict(sample.scene))
        return self.get_observation()

    def reset_to(self, state: dict[str, Any]) -> dict[str, np.ndarray]:
        """Restore ``{"states": flat row[, "scene": demo scene]}`` (see the module docstring)."""
        if "scene" in state and state["scene"] is not None:
            scene = state["scene"]
            self._load(json.loads(scene) if isinstance(scene, (str, bytes)) else scene)
        elif self._recorder is None:
            self._load(scene_to_dict(self._task.scene))
        flat = np.asarray(state["states"], dtype=float)
        names = self._recorder.object_names  # type: ignore[union-attr]
        layout = state_layout(len(self._task.robot.joint_names), names)
        width = layout[-1]["start"] + layout[-1]["size"]
        if flat.shape != (width,):
            raise MomagenError(f"reset_to: a state of this scene has {width} values (q, qd, poses of "
                               f"{', '.join(names) or 'no objects'}), got shape {flat.shape}")
        parts = split_state(flat, layout)
        self._backend.set_robot_q(parts["q"], parts["qd"])
        for name in names:
            self._backend.set_object_pose(name, T_from_pose7(parts[f"object_pose/{name}"]))
        self._checker.update(self._backend)
        self._success = self._checker.success()
        return self.get_observation()

    def _load(self, scene: dict[str, Any]) -> None:
        self._backend.load_scene(scene_from_data(scene, f"{self._env_name}: scene"))
        self._initial_scene = scene
        self._recorder = StepRecorder(self._backend, self._task.robot)
        self._checker.reset(self._backend)
        self._success = self._checker.success()

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, dict[str, Any]]:
        """One control step of ``action`` (``robot.action_layout``): observation, reward 1.0 once the
        task succeeded (else 0.0), done once it succeeded, and ``{"reason": ...}``."""
        self._require_scene()
        self._backend.step(action)
        self._checker.update(self._backend)
        self._success = self._checker.success()
        return self.get_observation(), self.get_reward(), self.is_done(), {"reason": self._checker.reason()}

    # ---------------------------------------------------------------- observations and state
    def get_observation(self) -> dict[str, np.ndarray]:
        obs = frames_to_obs(self._require_scene().observe())
        cameras = dict.fromkeys(k.rsplit("_", 1)[0] for k in self._image_keys)
        w = h = self._image_size
        images = {cam: self._backend.render(cam, w, h) for cam in cameras}
        for key in self._image_keys:
            cam, kind = key.rsplit("_", 1)
            img = images[cam]
            obs[key] = {"rgb": img.rgb, "depth": img.depth_m, "seg": img.segmentation}[kind]
            if self._postprocess_visual_obs and key in (ObsUtils.OBS_KEYS_TO_MODALITIES or {}):
                obs[key] = ObsUtils.process_obs(obs=obs[key], obs_key=key)
        return obs

    def get_state(self) -> dict[str, Any]:
        """``{"states": flat row, "scene": this episode's initial scene (JSON)}``, what :meth:`reset_to` takes."""
        frames = self._require_scene().observe()
        return {"states": frames.states()[0], "scene": json.dumps(self._initial_scene)}

    def get_reward(self) -> float:
        return 1.0 if self._success else 0.0

    def get_goal(self) -> dict[str, np.ndarray]:
        raise NotImplementedError("momagen tasks have no goal observation")

    def set_goal(self, **kwargs: Any) -> None:
        raise NotImplementedError("momagen tasks have no goal observation")

    def is_done(self) -> bool:
        return self._success

    def is_success(self) -> dict[str, bool]:
        return {"task": self._success}

    def render(self, mode: str = "rgb_array", height: int | None = None, width: int | None = None,
               camera_name: str | None = None) -> np.ndarray:
        """(H, W, 3) uint8 image of a robot camera (default: the head camera); ``mode`` must be ``rgb_array``."""
        if mode != "rgb_array":
            raise MomagenError(f"MomagenEnv.render: mode '{mode}' is not supported; use mode='rgb_array'")
        self._require_scene()
        return self._backend.render(camera_name or self._task.robot.head_camera, width, height).rgb

    # ---------------------------------------------------------------- what robomimic asks about
    @property
    def action_dimension(self) -> int:
        return self._task.robot.action_dim

    @property
    def name(self) -> str:
        return self._env_name

    @property
    def type(self) -> str:
        return ENV_TYPE

    @property
    def version(self) -> str:
        return FORMAT

    @property
    def base_env(self) -> SimBackend:
        return self._backend

    @property
    def task(self) -> TaskSpec:
        return self._task

    @property
    def rollout_exceptions(self) -> tuple[type[Exception], ...]:
        """A policy's non-finite action ends its rollout instead of the training run."""
        return (ActionError,)

    def serialize(self) -> dict[str, Any]:
        return {"env_name": self._env_name, "type": ENV_TYPE, "env_version": FORMAT,
                "env_kwargs": deepcopy(self._init_kwargs)}

    @classmethod
    def create_for_data_processing(cls, env_name: str, camera_names: Sequence[str], camera_height: int,
                                   camera_width: int, reward_shaping: bool, **kwargs: Any) -> MomagenEnv:
        """An env that observes ``<camera>_rgb`` of ``camera_names`` (square images only), unprocessed."""
        if camera_names and camera_height != camera_width:
            raise MomagenError(f"momagen renders square images; got {camera_height} x {camera_width}")
        kwargs.pop("image_keys", None)
        kwargs.pop("image_size", None)
        return cls(env_name=env_name, render=False, render_offscreen=bool(camera_names),
                   use_image_obs=bool(camera_names), postprocess_visual_obs=False,
                   image_keys=[f"{c}_rgb" for c in camera_names], image_size=camera_height or 128, **kwargs)

    def close(self) -> None:
        self._backend.close()

    def __repr__(self) -> str:
        return (f"MomagenEnv({self._env_name!r}, level={self._level}, seed={self._seed}, "
                f"backend={self._backend.name}, images={list(self._image_keys)})")

    # ---------------------------------------------------------------- helpers
    def _require_scene(self) -> StepRecorder:
        if self._recorder is None:
            raise MomagenError("MomagenEnv: call reset() or reset_to(state) first")
        return self._recorder

    def _choose_image_keys(self, image_keys: Sequence[str] | None, use_image_obs: bool) -> tuple[str, ...]:
        """The camera keys to observe; every key robomimic was configured with must be producible."""
        cameras = self._task.robot.cameras
        producible = {f"{c}_{k}" for c in cameras for k in IMAGE_KINDS}
        if image_keys is None:
            configured = set(ObsUtils.OBS_KEYS_TO_MODALITIES or {})
            unknown = sorted(configured - producible - set(OBS_KEYS))
            if unknown:
                raise MomagenError(f"robomimic's observation config asks for {', '.join(unknown)}, which MomagenEnv "
                                   f"does not produce; it gives {', '.join(OBS_KEYS)} and "
                                   f"<camera>_{{{','.join(IMAGE_KINDS)}}} for cameras {', '.join(cameras)}")
            image_keys = sorted(configured & producible) if use_image_obs else []
        for key in image_keys:
            if key not in producible:
                raise UnknownNameError("image key", key, producible)
        return tuple(image_keys)


def _load_task(name: str, task_path: str) -> TaskSpec:
    """The task at ``task_path`` if it exists and is ``name``, else the task ``name`` of ``tasks/``."""
    if task_path and Path(task_path).is_file():
        task = load_task(task_path)
        if task.name == name:
            return task
    return load_task(name)



def env_meta_from_dataset(dataset_path: str | Path, env_meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """The dataset's ``env_args`` (or ``env_meta``) with what only the dataset knows added to
    ``env_kwargs`` unless already set: ``level`` (the ``level`` attribute, if D0-D2) and
    ``image_size`` (from the ``render_obs`` attribute that ``python -m momagen.render_obs`` writes)."""
    with h5py.File(Path(dataset_path).expanduser(), "r") as f:
        attrs = f["data"].attrs
        meta = deepcopy(env_meta) if env_meta is not None else json.loads(attrs["env_args"])
        if meta.get("type") != ENV_TYPE:
            return meta
        kwargs = meta.setdefault("env_kwargs", {})
        level = attrs.get("level")
        level = level.decode() if isinstance(level, bytes) else level
        if level in LEVELS:
            kwargs.setdefault("level", str(level))
        if "render_obs" in attrs:
            kwargs.setdefault("image_size", int(json.loads(attrs["render_obs"])["size"]))
    return meta


def register() -> None:
    """Make robomimic build :class:`MomagenEnv` for ``type == "momagen"`` in this process (idempotent).

    Replaces two module attributes, each delegating to robomimic's own function:
    ``robomimic.utils.env_utils.get_env_class`` (our class for our type, robomimic's otherwise) and
    ``robomimic.utils.file_utils.get_env_metadata_from_dataset`` (adds :func:`env_meta_from_dataset`'s
    level and image size, so that checkpoints keep them too)."""
    if getattr(EnvUtils.get_env_class, "momagen_registered", False):
        return
    get_class = EnvUtils.get_env_class
    get_meta = FileUtils.get_env_metadata_from_dataset

    def get_env_class(env_meta: dict | None = None, env_type: Any = None, env: EnvBase | None = None) -> type:
        if EnvUtils.get_env_type(env_meta=env_meta, env_type=env_type, env=env) == ENV_TYPE:
            return MomagenEnv
        return get_class(env_meta=env_meta, env_type=env_type, env=env)

    def get_env_metadata_from_dataset(dataset_path: str) -> dict:
        return env_meta_from_dataset(dataset_path, get_meta(dataset_path))

    for patched, original in ((get_env_class, get_class), (get_env_metadata_from_dataset, get_meta)):
        patched.__doc__ = original.__doc__
        patched.momagen_registered = True  # type: ignore[attr-defined]
    EnvUtils.get_env_class = get_env_class
    FileUtils.get_env_metadata_from_dataset = get_env_metadata_from_dataset
