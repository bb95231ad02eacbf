"""A task is data: ``tasks/<name>/task.yaml`` plus its ``source_demo.hdf5``.

The file names the robot, a base scene (a layout from ``momagen/scenes`` or a path), the task
objects and the surface each stands on, the robot's start, the success predicate, the
randomisation of each level (D0, D1, D2) and the annotation of the source demo. It is loaded and
validated here, once, with errors that name the file, the field, the value and what was
expected. Adding a task that uses existing predicates and object kinds needs no Python.

Field reference (every field is checked; unknown fields are errors)::

    name: pick_cup
    description: one line
    robot: r1                              # momagen/robots/<robot>
    scene: apartment                       # momagen/scenes/<scene>.yaml or a path from this file
    robot_start: {base: [x, y, yaw], keyframe: canonical}
    objects:                               # task objects, placed on named surfaces
      - {name: cup, kind: cup, surface: dining_table/top, at: [dx, dy], yaw_deg: 0, params: {}}
    success: {predicate: lifted, object: cup, height_m: 0.1}      # see momagen.taskspec.predicates
    randomization:
      D0: {objects: {cup: {shift_m: 0.15, yaw_deg: 15}}}           # uniform shift around the default
      D1: {objects: {cup: {surface: dining_table/top, yaw_deg: 180}}}  # anywhere on a surface
      D2: {extends: D1, floor_obstacles: {...}, clutter: {...}}     # see momagen.taskspec.randomize
    sim: {physics_hz: 120}                 # optional BackendConfig overrides the task needs
    pointcloud_crop: {min: [-0.5, -1.0, -0.1], max: [1.5, 1.0, 2.0]}  # optional: point-cloud box (m) in the
                                           # robot base frame (momagen.obs.pointcloud); this is the default
    source_demo: source_demo.hdf5
    annotation:
      phases:                              # temporally ordered
        - type: uncoordinated              # or coordinated (both arms in one frame)
          left: {object_ref: cup, attached_obj: null, mp_end_step: 120, subtask_term_step: 200,
                 retract_type: no_retract, symmetric_object: false}
          right: null                      # idle arm

``at`` is the object's offset (m) from the surface centre in the surface's frame; ``object_ref``
is a scene body (a task object or furniture, e.g. ``sink``) or ``robot`` (the base frame, for
coordinated motions). The two step fields may be left out until the source demo is recorded
(``tools/record_source_demo.py`` writes them); give both or neither.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from momagen.errors import SpecError, UnknownNameError, read_yaml
from momagen.planning.collision import check_keyframes
from momagen.sim_backends.base import BackendConfig
from momagen.taskspec.levels import LevelSpec, validate_randomization
from momagen.taskspec.predicates import validate_success
from momagen.world.assets import build_body
from momagen.world.geometry import T_from_xyz_rpy
from momagen.world.robot import SIDES, RobotSpec, load_robot
from momagen.world.scene import SceneSpec, load_scene, resolve_surface

REPO_TASKS_DIR = Path(__file__).resolve().parents[2] / "tasks"
SCENES_DIR = Path(__file__).resolve().parents[1] / "scenes"
RETRACT_TYPES = ("no_retract", "retract_to_canonical_pose", "retract_to_canonical_pose_maintain_orn",
                 "retract_to_start_of_arm_mp")
PHASE_TYPES = ("uncoordinated", "coordinated")
ROBOT_FRAME = "robot"
DEFAULT_POINTCLOUD_CROP = ((-0.5, -1.0, -0.1), (1.5, 1.0, 2.0))
"""(min, max) corners (m) in the robot base frame of the point-cloud crop box of a task without
``pointcloud_crop``: the floor ahead of the robot out to 1.5 m, 1 m to either side, up to 2 m."""


@dataclass(frozen=True)
class Placement:
    """Where a task object stands by default: on ``support/surface`` at offset ``at`` (m), yaw (rad)."""

    support: str
    surface: str
    at: tuple[float, float]
    yaw_rad: float


@dataclass(frozen=True)
class ArmSubtask:
    """One arm's part of a phase (the annotation schema of the original MoMaGen)."""

    object_ref: str | None
    attached_obj: str | None
    mp_end_step: int | None  # None (both steps): not recorded yet
    subtask_term_step: int | None
    retract_type: str
    symmetric_object: bool


@dataclass(frozen=True)
class Phase:
    type: str
    arms: dict[str, ArmSubtask | None]

    @property
    def active_sides(self) -> tuple[str, ...]:
        return tuple(s for s in SIDES if self.arms.get(s) is not None)

    @property
    def recorded(self) -> bool:
        """Whether every active arm has its step indices (a task is annotated before its first recording)."""
        return all(a.mp_end_step is not None for a in self.arms.values() if a is not None)

    @property
    def end_step(self) -> int:
        return max(a.subtask_term_step for a in self.arms.values() if a is not None)  # type: ignore[type-var]


@dataclass(frozen=True)
class TaskSpec:
    """A loaded, validated task. ``scene`` already contains the task objects at their defaults."""

    name: str
    description: str
    path: Path
    robot: RobotSpec
    scene: SceneSpec
    objects: tuple[str, ...]
    placements: dict[str, Placement]
    success: dict[str, Any]
    randomization: dict[str, LevelSpec]
    source_demo: Path
    phases: tuple[Phase, ...]
    sim: dict[str, Any] = field(default_factory=dict)
    pointcloud_crop: tuple[tuple[float, float, float], tuple[float, float, float]] = DEFAULT_POINTCLOUD_CROP
    """(min, max) corners (m) of the point-cloud crop box in the robot base frame."""
    raw: dict[str, Any] = field(repr=False, default_factory=dict)

    @property
    def folder(self) -> Path:
        return self.path.parent

    def backend_config(self, **overrides: Any) -> BackendConfig:
        """The backend settings of this task: defaults, then the task's ``sim:``, then ``overrides``."""
        return BackendConfig.from_dict({**self.sim, **overrides}, where=str(self.path))


def available_tasks(tasks_dir: Path = REPO_TASKS_DIR) -> list[str]:
    return sorted(p.parent.name for p in tasks_dir.glob("*/task.yaml"))


def load_task(name_or_path: str | Path, tasks_dir: Path = REPO_TASKS_DIR) -> TaskSpec:
    """Load a task by name (a folder of ``tasks/``) or by a path to its folder or ``task.yaml``."""
    path = Path(name_or_path)
    if path.is_dir():
        path = path / "task.yaml"
    elif path.suffix not in (".yaml", ".yml"):
        candidate = tasks_dir / str(name_or_path) / "task.yaml"
        if not candidate.is_file():
            raise UnknownNameError("task", str(name_or_path), available_tasks(tasks_dir))
        path = candidate
    return _parse(path, read_yaml(path, "task"))


def _fail(path: Path, fld: str, msg: str) -> SpecError:
    return SpecError(path, fld, msg)


def _num(path: Path, fld: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _fail(path, fld, f"expected a number, got {value!r}")
    return float(value)


def _mapping(path: Path, fld: str, value: Any, allowed: set[str], required: set[str] = frozenset()) -> dict:
    if not isinstance(value, dict):
        raise _fail(path, fld, f"expected a mapping, got {value!r}")
    for key in value:
        if key not in allowed:
            raise _fail(path, f"{fld}.{key}" if fld else key, f"unknown field; expected one of {', '.join(sorted(allowed))}")
    for key in required:
        if key not in value:
            raise _fail(path, f"{fld}.{key}" if fld else key, "is required but missing")
    return value


def _parse(path: Path, data: Any) -> TaskSpec:
    top = _mapping(path, "", data, {"name", "description", "robot", "scene", "robot_start", "objects", "success",
                                     "randomization", "source_demo", "annotation", "sim", "pointcloud_crop"},
                   {"name", "robot", "scene", "objects", "success", "randomization", "annotation"})
    robot = load_robot(top["robot"]) if isinstance(top["robot"], str) else None
    if robot is None:
        raise _fail(path, "robot", f"expected a robot name, got {top['robot']!r}")
    check_keyframes(robot)

    scene_ref = top["scene"]
    scene_path = SCENES_DIR / f"{scene_ref}.yaml" if isinstance(scene_ref, str) and "/" not in scene_ref \
        and not scene_ref.endswith(".yaml") else path.parent / str(scene_ref)
    if not scene_path.is_file():
        known = sorted(p.stem for p in SCENES_DIR.glob("*.yaml"))
        raise _fail(path, "scene", f"scene '{scene_ref}' not found (shipped scenes: {', '.join(known)}, or a path)")
    scene = load_scene(scene_path)

    start = _mapping(path, "robot_start", top.get("robot_start", {}), {"base", "keyframe"})
    base = start.get("base", list(scene.robot_base_xyyaw))
    if not (isinstance(base, list) and len(base) == 3):
        raise _fail(path, "robot_start.base", f"expected [x, y, yaw] in m and rad, got {base!r}")
    base_t = tuple(_num(path, "robot_start.base", v) for v in base)
    keyframe = start.get("keyframe", scene.robot_keyframe)
    if keyframe not in robot.keyframes:
        raise _fail(path, "robot_start.keyframe", f"'{keyframe}' is not a keyframe of {robot.name} "
                                                   f"(keyframes: {', '.join(robot.keyframes)})")

    objects_raw = top["objects"]
    if not isinstance(objects_raw, list) or not objects_raw:
        raise _fail(path, "objects", "expected a non-empty list of task objects")
    bodies = list(scene.bodies)
    names: list[str] = []
    placements: dict[str, Placement] = {}
    for i, o in enumerate(objects_raw):
        fld = f"objects[{i}]"
        o = _mapping(path, fld, o, {"name", "kind", "surface", "at", "yaw_deg", "params"}, {"name", "kind", "surface"})
        name = o["name"]
        if not isinstance(name, str) or name in names or name in scene.names:
            raise _fail(path, f"{fld}.name", f"names must be unique strings not used by the scene, got {name!r}")
        current = SceneSpec(tuple(bodies), base_t, keyframe)  # type: ignore[arg-type]
        support, surf, T_world_surface, half = resolve_surface(current, o["surface"], path, f"{fld}.surface")
        at = o.get("at", [0.0, 0.0])
        if not (isinstance(at, list) and len(at) == 2):
            raise _fail(path, f"{fld}.at", f"expected [dx, dy] in m, got {at!r}")
        dx, dy = (_num(path, f"{fld}.at", v) for v in at)
        if abs(dx) > half[0] + 1e-9 or abs(dy) > half[1] + 1e-9:
            raise _fail(path, f"{fld}.at", f"[{dx}, {dy}] is off the surface '{o['surface']}' (half extents {half[0]:.3f}, "
                                           f"{half[1]:.3f} m)")
        yaw = math.radians(_num(path, f"{fld}.yaw_deg", o.get("yaw_deg", 0.0)))
        T = T_world_surface @ T_from_xyz_rpy((dx, dy, 0.0), (0.0, 0.0, yaw))
        bodies.append(build_body(name, o["kind"], T, o.get("params") or {}, file=path, field_name=fld))
        names.append(name)
        placements[name] = Placement(support.name, surf, (dx, dy), yaw)
    full_scene = SceneSpec(tuple(bodies), base_t, keyframe)  # type: ignore[arg-type]

    success = validate_success(top["success"], full_scene, path)
    randomization = validate_randomization(top["randomization"], full_scene, tuple(names), path)
    phases = _parse_annotation(top["annotation"], full_scene, tuple(names), path)
    sim = _mapping(path, "sim", top.get("sim", {}), {f.name for f in fields(BackendConfig)})
    BackendConfig.from_dict(sim, where=str(path))  # validates the values, naming the field
    crop = _parse_crop(path, top.get("pointcloud_crop"))
    demo = path.parent / str(top.get("source_demo", "source_demo.hdf5"))
    return TaskSpec(name=str(top["name"]), description=str(top.get("description", "")), path=path.resolve(),
                    robot=robot, scene=full_scene, objects=tuple(names), placements=placements, success=success,
                    randomization=randomization, source_demo=demo.resolve(), phases=phases, sim=dict(sim),
                    pointcloud_crop=crop, raw=top)


def _parse_crop(path: Path, raw: Any) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    if raw is None:
        return DEFAULT_POINTCLOUD_CROP
    box = _mapping(path, "pointcloud_crop", raw, {"min", "max"}, {"min", "max"})
    corners = []
    for key in ("min", "max"):
        v = box[key]
        if not (isinstance(v, list) and len(v) == 3):
            raise _fail(path, f"pointcloud_crop.{key}", f"expected [x, y, z] in m in the robot base frame, got {v!r}")
        corners.append(tuple(_num(path, f"pointcloud_crop.{key}", c) for c in v))
    lo, hi = corners
    if not all(a < b for a, b in zip(lo, hi)):
        raise _fail(path, "pointcloud_crop", f"min {list(lo)} must be below max {list(hi)} on every axis")
    return lo, hi  # type: ignore[return-value]


def _parse_annotation(raw: Any, scene: SceneSpec, objects: tuple[str, ...], path: Path) -> tuple[Phase, ...]:
    ann = _mapping(path, "annotation", raw, {"phases"}, {"phases"})
    if not isinstance(ann["phases"], list) or not ann["phases"]:
        raise _fail(path, "annotation.phases", "expected a non-empty list of phases")
    phases = []
    refs = set(scene.names) | {ROBOT_FRAME}
    for i, ph in enumerate(ann["phases"]):
        fld = f"annotation.phases[{i}]"
        ph = _mapping(path, fld, ph, {"type", *SIDES}, {"type"})
        if ph["type"] not in PHASE_TYPES:
            raise _fail(path, f"{fld}.type", f"expected one of {', '.join(PHASE_TYPES)}, got {ph['type']!r}")
        arms: dict[str, ArmSubtask | None] = {}
        for side in SIDES:
            a = ph.get(side)
            if a is None:
                arms[side] = None
                continue
            af = f"{fld}.{side}"
            a = _mapping(path, af, a, {"object_ref", "attached_obj", "mp_end_step", "subtask_term_step", "retract_type",
                                       "symmetric_object"}, {"object_ref"})
            if ("mp_end_step" in a) != ("subtask_term_step" in a):
                missing = "subtask_term_step" if "mp_end_step" in a else "mp_end_step"
                raise _fail(path, f"{af}.{missing}", "is missing: give both step fields, or neither before the first "
                                                     "recording (tools/record_source_demo.py writes them)")
            for key in ("object_ref", "attached_obj"):
                v = a.get(key)
                if v is not None and v not in refs:
                    raise _fail(path, f"{af}.{key}", f"'{v}' is not a scene body (a task object or furniture) or "
                                                     f"'{ROBOT_FRAME}' (task objects: {', '.join(objects)}; furniture: "
                                                     f"{', '.join(n for n in scene.names if n not in objects)})")
            for key in ("mp_end_step", "subtask_term_step"):
                if key in a and (not isinstance(a[key], int) or isinstance(a[key], bool) or a[key] < 0):
                    raise _fail(path, f"{af}.{key}", f"expected a step index >= 0, got {a[key]!r}")
            retract = a.get("retract_type", "no_retract")
            if retract not in RETRACT_TYPES:
                raise _fail(path, f"{af}.retract_type", f"expected one of {', '.join(RETRACT_TYPES)}, got {retract!r}")
            sym = a.get("symmetric_object", False)
            if not isinstance(sym, bool):
                raise _fail(path, f"{af}.symmetric_object", f"expected true or false, got {sym!r}")
            arms[side] = ArmSubtask(a["object_ref"], a.get("attached_obj"), a.get("mp_end_step"), a.get("subtask_term_step"),
                                    retract, sym)
        if not any(arms.values()):
            raise _fail(path, fld, "a phase needs at least one active arm")
        phases.append(Phase(ph["type"], arms))
    return tuple(phases)
