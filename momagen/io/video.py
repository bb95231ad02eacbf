"""Videos of runs: the eyes camera beside a third-person camera that keeps the robot in view."""

from __future__ import annotations

from pathlib import Path

import imageio.v2 as imageio
import numpy as np

from momagen.sim_backends import SimBackend
from momagen.world.geometry import T_look_at

EYES_PX = 256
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


class SideBySideVideo:
    """An mp4 of frames [eyes | third person]; ``add(backend)`` renders and appends one frame."""

    def __init__(self, path: str | Path, fps: int) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.writer = imageio.get_writer(str(self.path), fps=max(1, int(fps)), macro_block_size=1)
        self.frames = 0

    def add(self, backend: SimBackend, eyes_rgb: np.ndarray | None = None) -> None:
        if eyes_rgb is None:
            eyes_rgb = backend.render(backend.robot.head_camera, EYES_PX, EYES_PX).rgb
        third = backend.render_view(third_person_camera(backend), 60.0, *THIRD_PERSON_PX).rgb
        self.writer.append_data(np.concatenate([eyes_rgb, third], axis=1))
        self.frames += 1

    def close(self) -> None:
        self.writer.close()

    def __enter__(self) -> SideBySideVideo:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
