"""Cameras for a backend that cannot render: a PyBullet DIRECT client holding only the visual
shapes of the robot and the scene, posed from the simulating backend before each frame.

The mirror never steps. Its bodies are created in the order robot, then scene bodies, so their
PyBullet unique ids are 0 (robot) and 1..N (the scene bodies in scene order): the ids of the
segmentation images, which the owning backend uses as its body ids too. Measured with SAPIEN
3.0.3 in ``demo_room`` (``benchmarks/bench_core.py``): the eyes camera at 128x128 in 6.3 ms and at
256x256 in 27 ms, posing included (PyBullet's own: 7.0 and 21 ms).
"""

from __future__ import annotations

import weakref

import numpy as np
import pybullet as p

from momagen.sim_backends.base import CameraImage, Window
from momagen.sim_backends.tiny_render import render_tiny
from momagen.world.bodies import BodySpec, Shape
from momagen.world.geometry import matrix_to_quat
from momagen.world.robot import RobotSpec
from momagen.world.scene import SceneSpec

_MAX_SHAPES = 16  # a PyBullet visual shape array keeps 16 shapes (a longer one crashes the process)
_GEOM = {"box": p.GEOM_BOX, "cylinder": p.GEOM_CYLINDER, "sphere": p.GEOM_SPHERE}

ROBOT_ID = 0
"""Id of the robot in the mirror's segmentation images (the first body loaded)."""


def _disconnect(client: int) -> None:
    if p.isConnected(physicsClientId=client):
        p.disconnect(physicsClientId=client)


class PyBulletMirror:
    """The visual copy of ``robot`` in ``scene``. :meth:`pose` it, then :meth:`render_view`."""

    def __init__(self, robot: RobotSpec, scene: SceneSpec) -> None:
        self.client = cid = p.connect(p.DIRECT)
        self._finalizer = weakref.finalize(self, _disconnect, cid)
        uid = p.loadURDF(str(robot.urdf_path), useFixedBase=True, physicsClientId=cid)
        assert uid == ROBOT_ID, uid
        joint_index = {p.getJointInfo(uid, i, physicsClientId=cid)[1].decode(): i
                       for i in range(p.getNumJoints(uid, physicsClientId=cid))}
        self._joints = [joint_index[j] for j in robot.joint_names]
        self.body_ids: dict[str, int] = {}
        for k, body in enumerate(scene.bodies):
            self.body_ids[body.name] = self._build(body)
            assert self.body_ids[body.name] == k + 1, (body.name, self.body_ids[body.name])

    def close(self) -> None:
        self._finalizer()

    def _build(self, body: BodySpec) -> int:
        """A massless, collision-free multibody of the body's shapes; shapes beyond a shape array's 16
        go on fixed links."""
        cid = self.client
        chunks = [body.shapes[i:i + _MAX_SHAPES] for i in range(0, len(body.shapes), _MAX_SHAPES)] or [()]
        vis = [self._visual_array(c) if c else -1 for c in chunks]
        T = body.T_world_body
        n = len(vis) - 1
        return p.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=vis[0],
            basePosition=T[:3, 3].tolist(), baseOrientation=matrix_to_quat(T[:3, :3]).tolist(),
            linkMasses=[0.0] * n, linkCollisionShapeIndices=[-1] * n, linkVisualShapeIndices=vis[1:],
            linkPositions=[[0.0, 0.0, 0.0]] * n, linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * n,
            linkInertialFramePositions=[[0.0, 0.0, 0.0]] * n, linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * n,
            linkParentIndices=[0] * n, linkJointTypes=[p.JOINT_FIXED] * n, linkJointAxis=[[0.0, 0.0, 1.0]] * n,
            physicsClientId=cid)

    def _visual_array(self, shapes: tuple[Shape, ...]) -> int:
        return p.createVisualShapeArray(
            shapeTypes=[_GEOM[s.kind] for s in shapes],
            radii=[s.size[0] if s.kind != "box" else 0.0 for s in shapes],
            halfExtents=[[v / 2 for v in s.size] if s.kind == "box" else [0.0, 0.0, 0.0] for s in shapes],
            lengths=[s.size[1] if s.kind == "cylinder" else 0.0 for s in shapes],
            rgbaColors=[list(s.rgba) for s in shapes],
            visualFramePositions=[s.T_body_shape[:3, 3].tolist() for s in shapes],
            visualFrameOrientations=[matrix_to_quat(s.T_body_shape[:3, :3]).tolist() for s in shapes],
            physicsClientId=self.client)

    def pose(self, q: np.ndarray, T_world_bodies: dict[str, np.ndarray]) -> None:
        """Put the robot at ``q`` (``robot.joint_names`` order) and each named body at its ``T_world_body``."""
        cid = self.client
        for i, value in zip(self._joints, q.tolist()):
            p.resetJointState(ROBOT_ID, i, value, physicsClientId=cid)
        for name, T in T_world_bodies.items():
            p.resetBasePositionAndOrientation(self.body_ids[name], T[:3, 3].tolist(), matrix_to_quat(T[:3, :3]).tolist(),
                                              physicsClientId=cid)

    def render_view(self, T_world_camera: np.ndarray, fov_y_deg: float, width: int, height: int,
                    near: float, far: float, window: Window | None = None) -> CameraImage:
        return render_tiny(self.client, T_world_camera, fov_y_deg, width, height, near, far, window)
