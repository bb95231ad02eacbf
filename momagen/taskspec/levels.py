"""The randomisation levels of a task as data: D0, D1 and D2 parsed from ``task.yaml`` and validated
against the task's scene, and the placement geometry both the validation and the sampler use.

What each rule means is documented in :mod:`momagen.taskspec.randomize`, which samples scenes from
these specs. Every message names the file and the field.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from momagen.errors import SpecError, UnknownNameError
from momagen.world.assets import KINDS, body_surfaces
from momagen.world.bodies import BodySpec
from momagen.world.geometry import T_inv, yaw_of
from momagen.world.scene import SceneSpec, resolve_surface

LEVELS = ("D0", "D1", "D2")


# --- the level specs ----------------------------------------------------------------------------

@dataclass(frozen=True)
class SurfaceRef:
    """A placement surface ``support/surface`` of a static body, with its half extents (m)."""

    support: str
    surface: str
    half_extents: tuple[float, float]

    def __str__(self) -> str:
        return f"{self.support}/{self.surface}"

    def T_world_surface(self, scene: SceneSpec) -> np.ndarray:
        body = scene.body(self.support)
        return body.T_world_body @ body_surfaces(body)[self.surface].T_body_surface


@dataclass(frozen=True)
class ObjectRule:
    """Where a task object may go: on ``surface``, its centre uniform in ``at +- shift_m`` in the
    surface's x and y (``shift_m`` None: anywhere on the surface), its yaw uniform in
    ``yaw_rad +- yaw_range_rad`` (surface frame), its footprint always on the surface."""

    surface: SurfaceRef
    at: tuple[float, float]
    shift_m: float | None
    yaw_rad: float
    yaw_range_rad: float


@dataclass(frozen=True)
class FloorObstacles:
    """``count`` = [lo, hi] bodies of ``kinds`` on the floor, offset from ``near`` by [lo, hi] m in x and y."""

    count: tuple[int, int]
    distance_m: tuple[float, float]
    near: str
    kinds: tuple[str, ...]


@dataclass(frozen=True)
class Clutter:
    """``count`` = [lo, hi] bodies of ``kinds`` on ``near``'s surface, within +-``within_m`` of it."""

    count: tuple[int, int]
    within_m: float
    near: str
    kinds: tuple[str, ...]


@dataclass(frozen=True)
class LevelSpec:
    """One randomisation level; ``objects`` already includes the rules of the level it extends."""

    name: str
    objects: dict[str, ObjectRule]
    floor_obstacles: FloorObstacles | None = None
    clutter: Clutter | None = None
    extends: str | None = None


def validate_randomization(raw: Any, scene: SceneSpec, objects: tuple[str, ...], path: Path) -> dict[str, LevelSpec]:
    """Check a task's ``randomization`` section against its scene (task objects at their defaults)."""
    where = "randomization"
    if not isinstance(raw, dict):
        raise SpecError(path, where, f"expected a mapping with the levels {', '.join(LEVELS)}, got {raw!r}")
    for key in raw:
        if key not in LEVELS:
            raise SpecError(path, f"{where}.{key}", f"unknown level; expected {', '.join(LEVELS)}")
    own: dict[str, dict[str, ObjectRule]] = {}
    extras: dict[str, tuple[FloorObstacles | None, Clutter | None, str | None]] = {}
    for level in LEVELS:
        fld = f"{where}.{level}"
        if level not in raw:
            raise SpecError(path, fld, f"is required but missing (every task defines {', '.join(LEVELS)})")
        data = raw[level]
        _keys(path, fld, data, {"extends", "objects", "floor_obstacles", "clutter"})
        extends = data.get("extends")
        if extends is not None and (extends not in LEVELS or extends == level):
            others = ", ".join(lv for lv in LEVELS if lv != level)
            raise SpecError(path, f"{fld}.extends", f"expected another level ({others}), got {extends!r}")
        rules = data.get("objects") or {}
        if not isinstance(rules, dict):
            raise SpecError(path, f"{fld}.objects", f"expected a mapping of task object -> rule, got {rules!r}")
        own[level] = {}
        for name, rule in rules.items():
            if name not in objects:
                raise SpecError(path, f"{fld}.objects.{name}",
                                f"not a task object (task objects: {', '.join(objects)})")
            own[level][name] = _object_rule(rule, name, scene, objects, path, f"{fld}.objects.{name}")
        floor = data.get("floor_obstacles")
        clutter = data.get("clutter")
        extras[level] = (None if floor is None else _floor_obstacles(floor, objects, path, f"{fld}.floor_obstacles"),
                         None if clutter is None else _clutter(clutter, objects, path, f"{fld}.clutter"), extends)

    def merged(level: str, chain: tuple[str, ...]) -> dict[str, ObjectRule]:
        extends = extras[level][2]
        if extends is None:
            return dict(own[level])
        if extends in chain:
            raise SpecError(path, f"{where}.{level}.extends", f"levels extend each other in a cycle: "
                                                              f"{' -> '.join((*chain, level, extends))}")
        return {**merged(extends, (*chain, level)), **own[level]}

    levels = {level: LevelSpec(level, merged(level, ()), *extras[level]) for level in LEVELS}
    for level, spec in levels.items():
        if spec.clutter is not None and spec.clutter.near not in spec.objects and \
                default_placement(scene, spec.clutter.near) is None:
            raise SpecError(path, f"{where}.{level}.clutter.near", f"'{spec.clutter.near}' stands on no surface of "
                                                                   "the scene, so clutter cannot be put beside it")
    return levels


def _keys(path: Path, fld: str, value: Any, allowed: set[str], required: Sequence[str] = ()) -> None:
    if not isinstance(value, dict):
        raise SpecError(path, fld, f"expected a mapping with {', '.join(sorted(allowed))}, got {value!r}")
    for key in value:
        if key not in allowed:
            raise SpecError(path, f"{fld}.{key}", f"unknown field; expected one of {', '.join(sorted(allowed))}")
    for key in required:
        if key not in value:
            raise SpecError(path, f"{fld}.{key}", "is required but missing")


def _number(path: Path, fld: str, value: Any, lo: float = 0.0, hi: float = math.inf, unit: str = "m") -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= value <= hi:
        raise SpecError(path, fld, f"expected a number in [{lo:g}, {hi:g}] {unit}, got {value!r}")
    return float(value)


def _range(path: Path, fld: str, value: Any, integer: bool) -> tuple[Any, Any]:
    what = "integers" if integer else "numbers (m)"
    ok = isinstance(value, list) and len(value) == 2 and all(
        not isinstance(v, bool) and isinstance(v, int if integer else (int, float)) and v >= 0 for v in value)
    if not ok or value[0] > value[1]:
        raise SpecError(path, fld, f"expected [lo, hi] with 0 <= lo <= hi, {what}, got {value!r}")
    return (int(value[0]), int(value[1])) if integer else (float(value[0]), float(value[1]))


def _kinds(path: Path, fld: str, value: Any) -> tuple[str, ...]:
    if not isinstance(value, list) or not value:
        raise SpecError(path, fld, f"expected a non-empty list of object kinds, got {value!r}")
    for kind in value:
        if kind not in KINDS:
            raise SpecError(path, fld, str(UnknownNameError("object kind", str(kind), KINDS)))
    return tuple(value)


def _near(path: Path, fld: str, value: Any, objects: tuple[str, ...]) -> str:
    if value not in objects:
        raise SpecError(path, fld, f"expected a task object ({', '.join(objects)}), got {value!r}")
    return value


def _floor_obstacles(raw: Any, objects: tuple[str, ...], path: Path, fld: str) -> FloorObstacles:
    _keys(path, fld, raw, {"count", "distance_m", "near", "kinds"}, ("count", "distance_m", "near", "kinds"))
    return FloorObstacles(_range(path, f"{fld}.count", raw["count"], True),
                          _range(path, f"{fld}.distance_m", raw["distance_m"], False),
                          _near(path, f"{fld}.near", raw["near"], objects), _kinds(path, f"{fld}.kinds", raw["kinds"]))


def _clutter(raw: Any, objects: tuple[str, ...], path: Path, fld: str) -> Clutter:
    _keys(path, fld, raw, {"count", "within_m", "near", "kinds"}, ("count", "within_m", "near", "kinds"))
    within = _number(path, f"{fld}.within_m", raw["within_m"], 1e-3, 10.0)
    return Clutter(_range(path, f"{fld}.count", raw["count"], True), within,
                   _near(path, f"{fld}.near", raw["near"], objects), _kinds(path, f"{fld}.kinds", raw["kinds"]))


def _object_rule(raw: Any, name: str, scene: SceneSpec, objects: tuple[str, ...], path: Path, fld: str) -> ObjectRule:
    _keys(path, fld, raw, {"shift_m", "surface", "yaw_deg"})
    if ("shift_m" in raw) == ("surface" in raw):
        raise SpecError(path, fld, "expected either shift_m (m, around the default on the same surface) or "
                                   "surface ('body/surface', anywhere on it), not both or neither")
    yaw_range = math.radians(_number(path, f"{fld}.yaw_deg", raw.get("yaw_deg", 0.0), 0.0, 180.0, "deg"))
    default = default_placement(scene, name)
    if default is None:
        raise SpecError(path, fld, f"'{name}' does not stand on a surface of the scene, so it cannot be re-placed")
    if "shift_m" in raw:
        rule = ObjectRule(default.surface, default.at, _number(path, f"{fld}.shift_m", raw["shift_m"]),
                          default.yaw_rad, yaw_range)
    else:
        body, surf, _, half = resolve_surface(scene, raw["surface"], path, f"{fld}.surface")
        if not body.is_static or body.name in objects:
            raise SpecError(path, f"{fld}.surface", f"expected a surface of static furniture, got {raw['surface']!r}")
        rule = ObjectRule(SurfaceRef(body.name, surf, tuple(half)), (0.0, 0.0), None, default.yaw_rad, yaw_range)
    fp = Footprint.of(scene.body(name))
    if all(placement_region(rule, fp, yaw) is None for yaw in rule.yaw_rad + np.linspace(-yaw_range, yaw_range, 73)):
        lo, hi = fp.extents(0.0)
        window = "" if rule.shift_m is None else f" within +-{rule.shift_m:g} m of [{rule.at[0]:g}, {rule.at[1]:g}]"
        raise SpecError(path, fld, f"'{name}' ({hi[0] - lo[0]:.2f} x {hi[1] - lo[1]:.2f} m) does not fit on "
                                   f"{rule.surface} ({2 * rule.surface.half_extents[0]:.2f} x "
                                   f"{2 * rule.surface.half_extents[1]:.2f} m){window} at any yaw in "
                                   f"{math.degrees(rule.yaw_rad):.0f} +- {math.degrees(yaw_range):.0f} deg")
    return rule


# --- footprints and placement regions -----------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Footprint:
    """A body's colliding shapes seen from above, in its own frame: points (P, 2) in m, each grown by
    a radius (P,) (box corners 0, discs their radius). Conservative for tilted cylinders."""

    points: np.ndarray
    radii: np.ndarray

    @staticmethod
    def of(body: BodySpec) -> Footprint:
        pts, rad = [], []
        for s in body.shapes:
            if not s.collide:
                continue
            R, c = s.T_body_shape[:3, :3], s.T_body_shape[:3, 3]
            if s.kind == "box":
                signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
                pts += list((c + (signs * np.asarray(s.size) / 2) @ R.T)[:, :2])
                rad += [0.0] * 8
            elif s.kind == "cylinder":
                pts += [(c + sign * R[:, 2] * s.size[1] / 2)[:2] for sign in (-1, 1)]
                rad += [s.size[0]] * 2
            else:
                pts.append(c[:2])
                rad.append(s.size[0])
        return Footprint(np.array(pts, float).reshape(-1, 2), np.array(rad, float))

    def extents(self, yaw_rad: float) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi), each (2,): bounding rectangle of the body turned by ``yaw_rad``, about its origin."""
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        p = self.points @ np.array([[c, s], [-s, c]])
        return (p - self.radii[:, None]).min(0), (p + self.radii[:, None]).max(0)


def placement_region(rule: ObjectRule, fp: Footprint, yaw_rad: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Rectangle (lo, hi) of surface-frame centres that keep the footprint on the surface (and in the
    shift window), or None if there is none at this yaw."""
    lo, hi = fp.extents(yaw_rad)
    half = np.asarray(rule.surface.half_extents)
    r_lo, r_hi = -half - lo, half - hi
    if rule.shift_m is not None:
        at = np.asarray(rule.at)
        r_lo, r_hi = np.maximum(r_lo, at - rule.shift_m), np.minimum(r_hi, at + rule.shift_m)
    return None if np.any(r_lo > r_hi) else (r_lo, r_hi)


@dataclass(frozen=True)
class ObjectPlacement:
    """Where a body stands: on ``surface`` at offset ``at`` (m) and yaw (rad) in the surface frame."""

    surface: SurfaceRef
    at: tuple[float, float]
    yaw_rad: float


def default_placement(scene: SceneSpec, name: str) -> ObjectPlacement | None:
    """The static surface body ``name`` stands on exactly (as the task loader placed it), if any."""
    T_world_obj = scene.body(name).T_world_body
    for body in scene.bodies:
        if not body.is_static:
            continue
        for surf in body_surfaces(body).values():
            T = T_inv(body.T_world_body @ surf.T_body_surface) @ T_world_obj
            x, y, z = T[:3, 3]
            hx, hy = surf.half_extents
            if abs(z) < 1e-6 and abs(x) <= hx + 1e-9 and abs(y) <= hy + 1e-9 and abs(T[2, 2] - 1.0) < 1e-9:
                return ObjectPlacement(SurfaceRef(body.name, surf.name, tuple(surf.half_extents)), (float(x), float(y)),
                                       yaw_of(T))
    return None
