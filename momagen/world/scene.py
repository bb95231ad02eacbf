"""A scene is data: bodies made of primitive shapes, placed in the world, plus the robot's start.

The same :class:`SceneSpec` is read by every simulator backend and by the planning-world
collision checker, so what the planner avoids is exactly what the simulator collides with.
Bodies are built from an object *kind* in :mod:`momagen.world.assets` and a few parameters; a scene
file is YAML::

    robot: {base: [x, y, yaw], keyframe: canonical}
    bodies:
      - {name: table, kind: table, pose: [x, y, z, yaw], params: {size: [1.2, 0.8], height: 0.75}}
      - {name: cup, kind: cup, pose: [0.3, 0.1, 0.75, 0.0]}

A pose is ``[x, y, z, yaw]`` or ``[x, y, z, roll, pitch, yaw]`` (m, rad); ``z`` is the height of
the body's origin, which every kind puts at the bottom centre of the body, so ``z`` is the
height of the surface it stands on.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from momagen.errors import SpecError, UnknownNameError, read_yaml
from momagen.world.assets import body_surfaces, build_body
from momagen.world.bodies import BodySpec
from momagen.world.geometry import T_from_xyz_rpy


@dataclass(frozen=True)
class SceneSpec:
    """Bodies plus where the robot starts: base (x, y, yaw) and a keyframe name of its spec."""

    bodies: tuple[BodySpec, ...]
    robot_base_xyyaw: tuple[float, float, float] = (0.0, 0.0, 0.0)
    robot_keyframe: str = "canonical"

    def body(self, name: str) -> BodySpec:
        for b in self.bodies:
            if b.name == name:
                return b
        raise UnknownNameError("body", name, [b.name for b in self.bodies])

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.bodies)

    def replace_body(self, body: BodySpec) -> SceneSpec:
        return replace(self, bodies=tuple(body if b.name == body.name else b for b in self.bodies))


def pose_from_list(values: list[float], file: str | Path, field_name: str) -> np.ndarray:
    """``[x, y, z, yaw]`` or ``[x, y, z, roll, pitch, yaw]`` -> 4x4 transform."""
    if not isinstance(values, list) or len(values) not in (4, 6) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise SpecError(file, field_name, f"expected [x, y, z, yaw] or [x, y, z, roll, pitch, yaw] in m and rad, got {values!r}")
    v = [float(x) for x in values]
    return T_from_xyz_rpy(v[:3], (0.0, 0.0, v[3]) if len(v) == 4 else v[3:])


def resolve_surface(scene: SceneSpec, ref: str, path: Path, fld: str) -> tuple[BodySpec, str, np.ndarray, tuple[float, float]]:
    """``body/surface`` -> (body, surface name, T_world_surface, half extents)."""
    if not isinstance(ref, str) or "/" not in ref:
        raise SpecError(path, fld, f"expected 'body/surface' such as 'dining_table/top', got {ref!r}")
    body_name, surf = ref.split("/", 1)
    if body_name not in scene.names:
        raise SpecError(path, fld, f"no body '{body_name}' in the scene (bodies: {', '.join(scene.names)})")
    body = scene.body(body_name)
    surfaces = body_surfaces(body)
    if surf not in surfaces:
        raise SpecError(path, fld, f"body '{body_name}' has no surface '{surf}' (surfaces: {', '.join(surfaces) or 'none'})")
    s = surfaces[surf]
    return body, surf, body.T_world_body @ s.T_body_surface, s.half_extents


def scene_from_dict(data: Any, file: str | Path = "<scene>") -> SceneSpec:
    """Build a scene from parsed YAML; errors name the file and the field."""
    if not isinstance(data, dict):
        raise SpecError(file, None, "a scene must be a mapping with 'bodies' and 'robot'")
    unknown = set(data) - {"bodies", "robot"}
    if unknown:
        raise SpecError(file, sorted(unknown)[0], "unknown field; a scene has 'bodies' and 'robot'")
    bodies_raw = data.get("bodies")
    if not isinstance(bodies_raw, list) or not bodies_raw:
        raise SpecError(file, "bodies", "expected a non-empty list of bodies")
    bodies: list[BodySpec] = []
    for i, b in enumerate(bodies_raw):
        where = f"bodies[{i}]"
        if not isinstance(b, dict):
            raise SpecError(file, where, f"expected a mapping with name, kind and pose, got {b!r}")
        extra = set(b) - {"name", "kind", "pose", "params"}
        if extra:
            raise SpecError(file, f"{where}.{sorted(extra)[0]}", "unknown field; a body has name, kind, pose, params")
        for key in ("name", "kind", "pose"):
            if key not in b:
                raise SpecError(file, f"{where}.{key}", "is required but missing")
        if not isinstance(b["name"], str) or b["name"] in [x.name for x in bodies]:
            raise SpecError(file, f"{where}.name", f"names must be unique strings, got {b['name']!r}")
        T = pose_from_list(b["pose"], file, f"{where}.pose")
        params = b.get("params") or {}
        if not isinstance(params, dict):
            raise SpecError(file, f"{where}.params", f"expected a mapping, got {params!r}")
        bodies.append(build_body(b["name"], b["kind"], T, params, file=file, field_name=where))
    robot = data.get("robot") or {}
    if not isinstance(robot, dict):
        raise SpecError(file, "robot", f"expected a mapping with base and keyframe, got {robot!r}")
    base = robot.get("base", [0.0, 0.0, 0.0])
    if not (isinstance(base, list) and len(base) == 3 and all(isinstance(v, (int, float)) for v in base)):
        raise SpecError(file, "robot.base", f"expected [x, y, yaw] in m and rad, got {base!r}")
    keyframe = robot.get("keyframe", "canonical")
    if not isinstance(keyframe, str):
        raise SpecError(file, "robot.keyframe", f"expected a keyframe name, got {keyframe!r}")
    return SceneSpec(tuple(bodies), (float(base[0]), float(base[1]), float(base[2])), keyframe)


def load_scene(path: str | Path) -> SceneSpec:
    return scene_from_dict(read_yaml(path, "scene"), Path(path))
