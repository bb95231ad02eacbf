"""Building a SAPIEN (CPU PhysX) world from momagen's robot and scene data.

Kept apart from :mod:`momagen.sim_backends.sapien_backend` (which steps, reads and writes that
world) so that the translation of the data can be read and tested on its own:

* :func:`import_sapien` imports SAPIEN lazily, so that a machine without it can use every other
  backend, and says which extra to install when it is missing;
* :func:`urdf_without_visuals`: SAPIEN's URDF loader builds render materials for ``<visual>``
  elements and fails without a rendering device, and no loader flag skips them;
* :func:`robot_collision_groups`: PhysX collides every pair of articulation links that are not
  parent and child, so the robot spec's ``collision_ignore`` pairs become PhysX collision groups;
* :func:`build_body`: a :class:`~momagen.world.bodies.BodySpec` as one static or dynamic actor
  with the mass, centre of mass and inertia of :func:`~momagen.sim_backends.base.mass_properties`.
"""

from __future__ import annotations

import math
import tempfile
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from momagen.errors import MomagenError, SpecError
from momagen.sim_backends.base import BackendConfig, check_shapes, mass_properties
from momagen.world.bodies import BodySpec, Shape
from momagen.world.geometry import matrix_to_quat
from momagen.world.robot import RobotSpec

INSTALL_HINT = "pip install -e .[sapien]"
ROBOT_COLLISION_ID = 1
"""Collision "id group" (word 3) of every robot shape: ignore bits (word 2) act only within it."""
_NO_SELF_COLLISION_BIT = 1 << 31
# SAPIEN's cylinders lie along their x axis, momagen's (like URDF's) along z: a quarter turn about y.
_Q_X_TO_Z_WXYZ = (math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0)


def import_sapien() -> tuple[ModuleType, ModuleType]:
    """``(sapien, sapien.physx)``, or a one-line :class:`MomagenError` naming the extra to install."""
    try:
        with warnings.catch_warnings():  # "Failed to find system libvulkan": irrelevant without rendering
            warnings.simplefilter("ignore")
            import sapien
            import sapien.physx as physx
    except ImportError as exc:
        raise MomagenError(f"the sapien backend needs SAPIEN 3 ({exc}); install it with `{INSTALL_HINT}`") from None
    return sapien, physx


def pose_of(T: np.ndarray) -> Any:
    """A ``sapien.Pose`` of a 4x4 transform."""
    sapien, _ = import_sapien()
    x, y, z, w = matrix_to_quat(np.asarray(T, dtype=float)[:3, :3])
    return sapien.Pose(np.asarray(T, dtype=float)[:3, 3], [w, x, y, z])


def matrix_of(pose: Any) -> np.ndarray:
    """The 4x4 transform of a ``sapien.Pose`` (float64)."""
    return np.asarray(pose.to_transformation_matrix(), dtype=float)


def urdf_without_visuals(urdf_path: Path) -> str:
    """The URDF's text with every ``<visual>`` removed and mesh file names made absolute (the text is
    loaded from another folder)."""
    root = ET.parse(urdf_path).getroot()
    for link in root.findall("link"):
        for visual in link.findall("visual"):
            link.remove(visual)
    for mesh in root.iter("mesh"):
        name = mesh.get("filename", "")
        if name and not name.startswith("package://") and not Path(name).is_absolute():
            mesh.set("filename", str((urdf_path.parent / name).resolve()))
    return ET.tostring(root, encoding="unicode")


def robot_collision_groups(robot: RobotSpec, self_collision: bool) -> dict[str, list[int]]:
    """PhysX collision groups ``[type, affinity, ignore, id]`` of every robot link.

    Each ``collision_ignore`` pair gets its own bit of the ignore word, set on both of its links,
    so that exactly the listed pairs share a bit; without self-collision every link shares one more.
    The robot's R1 lists 11 pairs; the ignore word holds 31 (one bit is the no-self-collision bit)."""
    pairs = robot.collision_ignore
    if len(pairs) > 31:
        raise SpecError(robot.spec_path, "collision_ignore",
                        f"the sapien backend can ignore at most 31 link pairs (PhysX collision groups), got {len(pairs)}")
    ignore = dict.fromkeys(robot.links, 0)
    for bit, (a, b) in enumerate(pairs):
        ignore[a] |= 1 << bit
        ignore[b] |= 1 << bit
    if not self_collision:
        ignore = {link: bits | _NO_SELF_COLLISION_BIT for link, bits in ignore.items()}
    return {link: [1, 1, bits, ROBOT_COLLISION_ID] for link, bits in ignore.items()}


def collision_shape(shape: Shape, material: Any, patch_radius_m: float) -> Any:
    """The PhysX collision shape of a checked :class:`Shape`, placed in its body frame."""
    sapien, physx = import_sapien()
    local = pose_of(shape.T_body_shape)
    if shape.kind == "box":
        out = physx.PhysxCollisionShapeBox(np.asarray(shape.size, dtype=np.float32) / 2.0, material)
    elif shape.kind == "sphere":
        out = physx.PhysxCollisionShapeSphere(float(shape.size[0]), material)
    else:
        out = physx.PhysxCollisionShapeCylinder(float(shape.size[0]), float(shape.size[1]) / 2.0, material)
        local = local * sapien.Pose(q=_Q_X_TO_Z_WXYZ)
    out.local_pose = local
    if patch_radius_m > 0.0:
        out.patch_radius = patch_radius_m
        out.min_patch_radius = patch_radius_m
    return out


def build_body(scene: Any, body: BodySpec, config: BackendConfig) -> tuple[Any, Any]:
    """``(entity, rigid component)`` of one scene body, added to ``scene``; visual-only shapes are left
    to the renderer. Static bodies get the config's torsional friction as a patch radius
    (``spinning_friction / friction``: PhysX bounds the torque by mu * normal force * radius)."""
    sapien, physx = import_sapien()
    check_shapes(body)
    material = physx.PhysxMaterial(float(body.friction), float(body.friction), 0.0)
    patch = config.spinning_friction / body.friction if body.is_static and body.friction > 0 else 0.0
    if body.is_static:
        component = physx.PhysxRigidStaticComponent()
    else:
        component = physx.PhysxRigidDynamicComponent()
    for shape in body.shapes:
        if shape.collide:
            component.attach(collision_shape(shape, material, patch))
    if not body.is_static:
        mp = mass_properties(body)
        component.set_mass(float(mp.mass))
        component.set_cmass_local_pose(pose_of(mp.T_body_com))
        component.set_inertia(mp.inertia_diag.astype(np.float32))
    entity = sapien.Entity()
    entity.name = body.name
    entity.add_component(component)
    entity.set_pose(pose_of(body.T_world_body))
    scene.add_entity(entity)
    return entity, component


ROBOT_LINK_FRICTION = 0.5
"""Coulomb friction of the robot's links other than the fingers: PyBullet's default for URDF links
without a ``<contact>`` element, which the R1 URDF has none of."""


def load_robot(scene: Any, robot: RobotSpec, config: BackendConfig) -> Any:
    """The robot as a fixed-root articulation in ``scene``, its links in their collision groups, its
    fingers with the config's friction. The URDF text goes through a temporary file (the loader reads
    files only)."""
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    loader.set_material(ROBOT_LINK_FRICTION, ROBOT_LINK_FRICTION, 0.0)
    fingers = {link for arm in robot.arms.values() for link in arm.finger_links}
    patch = config.finger_spinning_friction / config.finger_friction if config.finger_friction > 0 else 0.0
    for link in fingers:
        loader.set_link_material(link, config.finger_friction, config.finger_friction, 0.0)
        if patch > 0.0:
            loader.set_link_patch_radius(link, patch)
            loader.set_link_min_patch_radius(link, patch)
    with tempfile.TemporaryDirectory(prefix="momagen_sapien_") as folder:
        path = Path(folder) / robot.urdf_path.name
        path.write_text(urdf_without_visuals(robot.urdf_path))
        articulation = loader.load(str(path))
    if articulation is None:
        raise MomagenError(f"SAPIEN loaded no articulation from {robot.urdf_path}")
    groups = robot_collision_groups(robot, config.self_collision)
    for link in articulation.links:
        for shape in link.collision_shapes:
            shape.set_collision_groups(groups.get(link.name, [1, 1, 0, ROBOT_COLLISION_ID]))
    return articulation
