"""Videos of runs: the robot's own cameras (eyes, then both wrists) beside a third-person camera
that keeps the robot in view."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import imageio.v2 as imageio
import numpy as np

from momagen.sim_backends import SimBackend
from momagen.world.geometry import T_look_at

CAMERA_PX = 256  # each robot camera's tile (square)
THIRD_PERSON_PX = (384, 256)
# Third-person viewpoints in the base frame (m), tried in order: the first with a clear line of
# sight to the robot wins, so the camera never ends up behind a wall or inside furniture.
VIEWPOINTS = np.array([[0.9, -2.0, 1.5], [0.9, 2.0, 1.5], [-2.0, -0.9, 1.6], [-2.0, 0.9, 1.6], [2.2, 0.0, 1.6],
                       [0.6, -1.2, 1.8], [0.6, 1.2, 1.8], [-1.2, 0.0, 2.0]])
LOOK_AT_BASE = np.array([0.4, 0.0, 0.8])


def third_person_camera(backend: SimBackend) -> np.ndarray:
    """``T_world_camera`` of a viewpoint around the robot from which the robot is unoccluded."""
    T = backend.link_pose(backend.robot.base_link)
    target = T[:3, :3] @ LOOK_AT_BASE + T[:3, 3]
    eyes = VIEWPOINTS @ T[:3, :3].T + T[:3, 3]
    hits = backend.ray_cast(eyes, np.repeat(target[None], len(eyes), axis=0))
    clear = np.flatnonzero(~hits.hit | (hits.body_id == backend.robot_id))
    return T_look_at(eyes[clear[0] if clear.size else 0], target)


def robot_cameras(backend: SimBackend) -> tuple[str, ...]:
    """Every camera of the robot, the head camera first (eyes, left wrist, right wrist for R1)."""
    robot = backend.robot
    return (robot.head_camera, *(c for c in robot.cameras if c != robot.head_camera))


class SideBySideVideo:
    """An mp4 of frames [camera tiles | third person]; ``add(backend)`` renders and appends one frame.

    ``cameras`` are robot cameras (default :func:`robot_cameras`, resolved at the first frame), each
    a :data:`CAMERA_PX` square tile, followed by the :data:`THIRD_PERSON_PX` view."""

    def __init__(self, path: str | Path, fps: int, cameras: Sequence[str] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.writer = imageio.get_writer(str(self.path), fps=max(1, int(fps)), macro_block_size=1)
        self.cameras = None if cameras is None else tuple(cameras)
        self.frames = 0

    def add(self, backend: SimBackend, rendered: dict[str, np.ndarray] | None = None) -> None:
        """Append one frame; ``rendered`` holds camera images already rendered at :data:`CAMERA_PX`."""
        if self.cameras is None:
            self.cameras = robot_cameras(backend)
        rendered = rendered or {}
        tiles = [rendered[c] if c in rendered else backend.render(c, CAMERA_PX, CAMERA_PX).rgb for c in self.cameras]
        third = backend.render_view(third_person_camera(backend), 60.0, *THIRD_PERSON_PX).rgb
        self.writer.append_data(np.concatenate([*tiles, third], axis=1))
        self.frames += 1

    def close(self) -> None:
        self.writer.close()

    def __enter__(self) -> SideBySideVideo:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
