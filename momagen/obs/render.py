"""Camera images of recorded states: a demo's scene in a backend, each step's state restored exactly.

A row of a demo's ``states`` (see :func:`momagen.io.demos.state_layout`) holds the robot's joint
positions and the pose of every recorded object; restoring it teleports the robot and the objects
there, with no physics step, so that rendering step ``t`` shows what the robot saw before
``actions[t]`` and does not depend on which steps were rendered before it. Bodies the demo did not
record (furniture, walls) stay where its initial scene put them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from momagen.errors import SpecError, UnknownNameError
from momagen.io.demos import Demo, T_from_pose7, read_attrs, split_state
from momagen.io.replay import backend_config_for, scene_for_demo
from momagen.sim_backends import SimBackend, make_backend
from momagen.sim_backends.base import CameraImage
from momagen.world.robot import RobotSpec


@dataclass(frozen=True, eq=False)
class RecordedStates:
    """The flat ``states`` of one demo split by :func:`~momagen.io.demos.state_layout`.

    ``q`` (T, n_joints) in ``robot.joint_names`` order (m, rad); ``object_poses`` name -> (T, 7),
    position (m) and quaternion xyzw of the body frame in the world."""

    q: np.ndarray
    object_poses: dict[str, np.ndarray]

    def __len__(self) -> int:
        return int(self.q.shape[0])


def read_states(path: str | Path, demo: str) -> RecordedStates:
    """``data/<demo>/states`` of ``path``; a missing ``states`` or layout is a :class:`SpecError`."""
    with h5py.File(path, "r") as f:
        return group_states(f[f"data/{demo}"], path)


def group_states(g: h5py.Group, path: str | Path) -> RecordedStates:
    """The ``states`` of an open demo group ``g`` (``data/<demo>`` of the file ``path``, named in errors)."""
    path = Path(path)
    where = g.name.lstrip("/")
    if "states" not in g:
        raise SpecError(path, f"{where}/states", "is missing: observations are rendered from the recorded "
                                                 "states, so this dataset cannot be rendered")
    layout = read_attrs(g.attrs).get("state_layout")
    if not isinstance(layout, list):
        raise SpecError(path, f"{where}.attrs.state_layout", "is missing: cannot tell what the states hold")
    states = np.asarray(g["states"][()], dtype=float)
    parts = split_state(states, layout)
    if "q" not in parts or states.ndim != 2 or states.shape[1] < max(e["start"] + e["size"] for e in layout):
        raise SpecError(path, f"{where}/states", f"shape {states.shape} does not match its state_layout")
    poses = {k.split("/", 1)[1]: v for k, v in parts.items() if k.startswith("object_pose/")}
    return RecordedStates(q=parts["q"], object_poses=poses)


def check_cameras(robot: RobotSpec, cameras: Sequence[str]) -> None:
    """An :class:`UnknownNameError` listing the robot's cameras for a name it does not have."""
    for name in cameras:
        if name not in robot.cameras:
            raise UnknownNameError("camera", name, robot.cameras)


class StateRenderer:
    """One demo's initial scene loaded in a backend; :meth:`render` shows any of its recorded steps.

    ``robot`` is the demo's robot (its task's). Close it (or use it as a context manager) to free
    the simulator."""

    def __init__(self, demo: Demo, states: RecordedStates, robot: RobotSpec, backend_name: str | None = None) -> None:
        self.demo = demo
        self.states = states
        self.robot = robot
        name = backend_name or str(demo.attrs.get("backend") or "pybullet")
        self.backend: SimBackend = make_backend(name, robot, backend_config_for(demo))
        self.backend.load_scene(scene_for_demo(demo))
        missing = sorted(set(states.object_poses) - set(self.backend.object_names))
        if missing:
            raise SpecError(str(demo.path), f"data/{demo.name}.attrs.state_layout",
                            f"records objects that are not in its scene: {', '.join(missing)}")

    def restore(self, step: int) -> None:
        """Teleport the robot and every recorded object to their state before ``actions[step]``."""
        self.backend.set_robot_q(self.states.q[step])
        for name, poses in self.states.object_poses.items():
            self.backend.set_object_pose(name, T_from_pose7(poses[step]))

    def render(self, step: int, cameras: Sequence[str], size: int) -> dict[str, CameraImage]:
        """``size`` x ``size`` images of ``cameras`` at recorded ``step``."""
        self.restore(step)
        return {cam: self.backend.render(cam, size, size) for cam in cameras}

    def T_world_base(self) -> np.ndarray:
        """The robot base link's frame in the world at the last restored step."""
        return self.backend.link_pose(self.robot.base_link)

    def segmentation_names(self) -> dict[int, str]:
        """Segmentation id -> body name (the robot's name for the robot, ``background`` for -1)."""
        ids = {-1: "background", self.backend.robot_id: self.robot.name}
        ids.update({self.backend.object_id(n): n for n in self.backend.object_names})
        return dict(sorted(ids.items()))

    def close(self) -> None:
        self.backend.close()

    def __enter__(self) -> StateRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
