"""Success predicates of tasks: a registry of checkers, validated from ``task.yaml`` and evaluated
on a running backend.

A task's ``success`` field names a predicate and gives its parameters::

    success: {predicate: lifted, object: cup, height_m: 0.10}
    success: {predicate: inside, object: teacup, container: sink/basin, depth_m: 0.22}
    success: {predicate: stacked, objects: [plate_c, plate_b, plate_a]}          # bottom first
    success: {predicate: placed_on, object: cup, surface: shelf/board_1, upright_deg: 10}
    success: {predicate: dust_removed, object: frying_pan, tool: brush, count: 16, radius_m: 0.09,
              fraction: 0.8}

Each predicate is a :class:`SuccessChecker` subclass registered with :func:`register_predicate`;
it declares its parameters as :class:`Param` entries, so :func:`validate_success` checks any
predicate (unknown fields, missing fields, bodies and surfaces that do not exist) without code of
its own. Evaluation::

    checker = make_checker(task)
    checker.reset(backend)            # right after load_scene: initial poses, dust
    for action in actions:
        backend.step(action)
        checker.update(backend)       # every control step
    checker.success(), checker.reason()

:meth:`SuccessChecker.success` is the verdict of the latest :meth:`~SuccessChecker.update` (the
state now, so a cup lifted and dropped again is a failure); :attr:`SuccessChecker.first_success_step`
records when it first held.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, TypeVar

import numpy as np

from momagen.errors import SpecError
from momagen.taskspec.dust import Dust, DustState
from momagen.world.assets import body_surfaces
from momagen.world.geometry import T_inv
from momagen.world.scene import SceneSpec, resolve_surface

if TYPE_CHECKING:
    from momagen.sim_backends.base import SimBackend

REQUIRED = object()
PARAM_KINDS = ("body", "surface", "bodies", "number", "count")
SUPPORT_NORMAL_Z = 0.5  # a contact whose normal is this close to vertical supports the object from below
TOUCH_M = 1e-3  # contacts at most this far apart count


class HasSuccess(Protocol):
    """What :func:`make_checker` reads of a task (a :class:`~momagen.taskspec.task.TaskSpec`): its
    validated ``success`` mapping. A protocol, so that this module does not import the task model
    that is built from it."""

    @property
    def success(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class Param:
    """One parameter of a predicate.

    ``kind``: ``body`` (a scene body name), ``surface`` (``body/surface``), ``bodies`` (a list of at
    least two distinct body names), ``number`` (a float within [``low``, ``high``]) or ``count``
    (an integer within [``low``, ``high``]). ``default`` is :data:`REQUIRED` for required ones.
    """

    kind: str
    doc: str
    default: Any = REQUIRED
    low: float = -math.inf
    high: float = math.inf


class SuccessChecker(abc.ABC):
    """Evaluates one predicate on a backend; one instance per episode (or reset between them)."""

    name: ClassVar[str] = "abstract"
    params: ClassVar[dict[str, Param]] = {}

    def __init__(self, spec: dict[str, Any]) -> None:
        self.spec = dict(spec)
        self._ok = False
        self._reason = "not evaluated yet (call reset and update)"
        self.steps = 0
        self.first_success_step: int | None = None
        self.initial_poses: dict[str, np.ndarray] = {}

    @classmethod
    def check(cls, values: dict[str, Any], scene: SceneSpec, path: Path) -> None:
        """Cross-field checks beyond the :class:`Param` declarations; raise :class:`SpecError`."""
        return None

    @property
    def objects(self) -> tuple[str, ...]:
        """Scene bodies whose initial poses the predicate needs."""
        out: list[str] = []
        for key, p in self.params.items():
            value = self.spec[key]
            if p.kind == "body":
                out.append(value)
            elif p.kind == "bodies":
                out += list(value)
            elif p.kind == "surface":
                out.append(value.split("/", 1)[0])
        return tuple(dict.fromkeys(out))

    def reset(self, backend: SimBackend) -> None:
        """Record the initial poses; call right after ``load_scene`` (before any step)."""
        self.initial_poses = {n: backend.object_pose(n) for n in self.objects}
        self.steps = 0
        self.first_success_step = None
        self._ok, self._reason = self.evaluate(backend)

    def update(self, backend: SimBackend) -> None:
        """Evaluate after one more control step."""
        self.steps += 1
        self._ok, self._reason = self.evaluate(backend)
        if self._ok and self.first_success_step is None:
            self.first_success_step = self.steps

    def success(self) -> bool:
        return self._ok

    def reason(self) -> str:
        return self._reason

    @property
    def dust_state(self) -> DustState | None:
        """The dust markers, for predicates that have them."""
        return None

    @abc.abstractmethod
    def evaluate(self, backend: SimBackend) -> tuple[bool, str]:
        """Whether the predicate holds now, and a one-line reason with the numbers."""


PREDICATES: dict[str, type[SuccessChecker]] = {}
C = TypeVar("C", bound=type[SuccessChecker])


def register_predicate(name: str) -> Callable[[C], C]:
    """Class decorator registering a :class:`SuccessChecker` subclass as predicate ``name``."""

    def wrap(cls: C) -> C:
        if name in PREDICATES and PREDICATES[name] is not cls:
            raise ValueError(f"predicate '{name}' is already registered to {PREDICATES[name].__name__}")
        for key, p in cls.params.items():
            if p.kind not in PARAM_KINDS:
                raise ValueError(f"predicate '{name}', parameter '{key}': kind must be one of {PARAM_KINDS}")
        cls.name = name
        PREDICATES[name] = cls
        return cls

    return wrap


def available_predicates() -> list[str]:
    return sorted(PREDICATES)


def validate_success(raw: Any, scene: SceneSpec, path: Path) -> dict[str, Any]:
    """The ``success`` field of a task, checked against ``scene``, with defaults filled in.

    Raises :class:`SpecError` naming the field; an unknown predicate lists the valid ones."""
    fld = "success"
    if not isinstance(raw, dict) or "predicate" not in raw:
        raise SpecError(path, fld, f"expected a mapping with 'predicate' (one of {', '.join(available_predicates())}), "
                                   f"got {raw!r}")
    name = raw["predicate"]
    if isinstance(name, bool):  # YAML 1.1 reads unquoted on/off/yes/no/true/false as booleans
        raise SpecError(path, f"{fld}.predicate", f"YAML read the predicate name as the boolean {name} (an unquoted "
                                                  f"on/off/yes/no); quote it, e.g. predicate: 'on', and use one of "
                                                  f"{', '.join(available_predicates())}")
    if name not in PREDICATES:
        raise SpecError(path, f"{fld}.predicate", f"unknown predicate {name!r}; valid predicates are: "
                                                  f"{', '.join(available_predicates())}")
    cls = PREDICATES[name]
    for key in raw:
        if key != "predicate" and key not in cls.params:
            raise SpecError(path, f"{fld}.{key}", f"unknown field of predicate '{name}'; it takes "
                                                  f"{', '.join(cls.params) or 'nothing'}")
    values: dict[str, Any] = {"predicate": name}
    for key, p in cls.params.items():
        if key not in raw:
            if p.default is REQUIRED:
                raise SpecError(path, f"{fld}.{key}", f"is required by predicate '{name}' ({p.doc})")
            values[key] = p.default
            continue
        values[key] = _check_param(p, raw[key], scene, path, f"{fld}.{key}")
    cls.check(values, scene, path)
    return values


def _check_param(p: Param, value: Any, scene: SceneSpec, path: Path, fld: str) -> Any:
    if p.kind == "body":
        if not isinstance(value, str) or value not in scene.names:
            raise SpecError(path, fld, f"{value!r} is not a body of the scene (bodies: {', '.join(scene.names)})")
        return value
    if p.kind == "surface":
        resolve_surface(scene, value, path, fld)
        return value
    if p.kind == "bodies":
        if not isinstance(value, list) or len(value) < 2 or len(set(map(str, value))) != len(value):
            raise SpecError(path, fld, f"expected a list of at least two distinct body names, got {value!r}")
        for i, v in enumerate(value):
            _check_param(Param("body", p.doc), v, scene, path, f"{fld}[{i}]")
        return list(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or (p.kind == "count" and not isinstance(value, int)):
        raise SpecError(path, fld, f"expected {'an integer' if p.kind == 'count' else 'a number'} ({p.doc}), "
                                   f"got {value!r}")
    if not p.low <= value <= p.high:
        raise SpecError(path, fld, f"{value} is outside [{p.low}, {p.high}] ({p.doc})")
    return int(value) if p.kind == "count" else float(value)


def make_checker(task: HasSuccess) -> SuccessChecker:
    """A fresh checker of ``task.success``; call :meth:`SuccessChecker.reset` after loading the scene."""
    return checker_from_spec(task.success)


def checker_from_spec(success: dict[str, Any]) -> SuccessChecker:
    """A checker from an already validated ``success`` mapping (see :func:`validate_success`)."""
    return PREDICATES[success["predicate"]]({k: v for k, v in success.items() if k != "predicate"})


def _dynamic(scene: SceneSpec, name: str, path: Path, fld: str) -> None:
    if scene.body(name).is_static:
        raise SpecError(path, fld, f"'{name}' is a static {scene.body(name).kind}; the predicate needs a movable "
                                   "object")


def _finger_contacts(backend: SimBackend, name: str) -> dict[str, set[str]]:
    """Per arm, its finger links touching ``name`` (contacts of the last step)."""
    spec = backend.robot
    touching = {c.link_b for c in backend.contacts(body_a=name, body_b=spec.name) if c.distance <= TOUCH_M}
    return {side: touching & set(arm.finger_links) for side, arm in spec.arms.items()}


def _holders(backend: SimBackend, name: str, fingers: dict[str, set[str]] | None = None) -> list[str]:
    """The arms holding ``name``: every finger touching it (``fingers``: :func:`_finger_contacts`, read
    if not given), or (assisted grasps) attached to it."""
    fingers = _finger_contacts(backend, name) if fingers is None else fingers
    return [side for side, arm in backend.robot.arms.items()
            if fingers[side] == set(arm.finger_links) or backend.held_object(side) == name]


def _not_released(backend: SimBackend, name: str) -> str:
    """Why ``name`` is not released (held, or a finger still on it), or "" when it is free of the hands."""
    fingers = _finger_contacts(backend, name)
    if holders := _holders(backend, name, fingers):
        return f"{name} is still held by the {' and '.join(holders)} gripper"
    touching = sorted(link for links in fingers.values() for link in links)
    return f"{', '.join(touching)} still touches {name}" if touching else ""


def _supports(backend: SimBackend, name: str) -> list[str]:
    """Bodies other than the robot that hold ``name`` up from below (contacts of the last step)."""
    robot = backend.robot.name
    return sorted({c.body_b for c in backend.contacts(body_a=name)
                   if c.body_b != robot and c.distance <= TOUCH_M and c.normal[2] >= SUPPORT_NORMAL_Z})


@register_predicate("lifted")
class Lifted(SuccessChecker):
    """The object's origin is at least ``height_m`` above where it started, a gripper holds it (both
    fingers on it, or attached) and nothing but the robot holds it up."""

    params = {"object": Param("body", "the object to lift"),
              "height_m": Param("number", "rise of the object's origin in m", low=0.0)}

    @classmethod
    def check(cls, values, scene, path):
        _dynamic(scene, values["object"], path, "success.object")

    def evaluate(self, backend):
        name, h = self.spec["object"], self.spec["height_m"]
        rise = float(backend.object_pose(name)[2, 3] - self.initial_poses[name][2, 3])
        if rise < h:
            return False, f"{name} rose {rise:.3f} m < {h:.3f} m"
        supports = _supports(backend, name)
        if supports:
            return False, f"{name} rose {rise:.3f} m but rests on {', '.join(supports)}"
        holders = _holders(backend, name)
        if not holders:
            return False, f"{name} rose {rise:.3f} m but no gripper holds it (flung or falling)"
        return True, f"{name} rose {rise:.3f} m >= {h:.3f} m, held by the {' and '.join(holders)} gripper, nothing under it"


class _OnSurface(SuccessChecker):
    """A checker of an object with respect to a surface ``spec[surface_key]`` (``body/surface``)."""

    surface_key: ClassVar[str] = "surface"

    @classmethod
    def check(cls, values, scene, path):
        _dynamic(scene, values["object"], path, "success.object")

    def reset(self, backend):
        body, surf = self.spec[self.surface_key].split("/", 1)
        s = body_surfaces(backend.scene.body(body))[surf]
        self._body, self._T_body_surface, self._half = body, s.T_body_surface, s.half_extents
        super().reset(backend)

    def in_surface(self, backend, point_world: np.ndarray) -> np.ndarray:
        """(x, y, z) of ``point_world`` in the surface's frame (m), the surface's body where it is now."""
        T_world_surface = backend.object_pose(self._body) @ self._T_body_surface
        return (T_inv(T_world_surface) @ np.append(point_world, 1.0))[:3]

    def over(self, x: float, y: float) -> bool:
        return abs(x) <= self._half[0] and abs(y) <= self._half[1]


@register_predicate("inside")
class Inside(_OnSurface):
    """The object's origin is over a container's surface rectangle (in its frame) and between 2 cm
    below it and ``depth_m`` above it, it rests on the container (a contact with it) and the hands
    have let go of it (no finger on it)."""

    params = {"object": Param("body", "the object to put in"),
              "container": Param("surface", "the container's floor as body/surface, e.g. sink/basin"),
              "depth_m": Param("number", "height above the floor that still counts as inside, m", low=0.0)}
    below_m: ClassVar[float] = 0.02
    surface_key: ClassVar[str] = "container"

    def evaluate(self, backend):
        name = self.spec["object"]
        x, y, z = self.in_surface(backend, backend.object_pose(name)[:3, 3])
        where = f"{name} at ({x:+.3f}, {y:+.3f}, {z:+.3f}) m in {self.spec['container']}"
        if not self.over(x, y):
            return False, f"{where}: outside the {2 * self._half[0]:.2f} x {2 * self._half[1]:.2f} m rectangle"
        if not -self.below_m <= z <= self.spec["depth_m"]:
            return False, f"{where}: height not within [-{self.below_m}, {self.spec['depth_m']}] m"
        if why := _not_released(backend, name):
            return False, f"{where}: {why}"
        if not any(c.body_b == self._body and c.distance <= TOUCH_M for c in backend.contacts(body_a=name)):
            return False, f"{where}: not resting on {self._body}"
        return True, f"{where}: inside, released"


@register_predicate("stacked")
class Stacked(SuccessChecker):
    """Each object rests on the one before it: origin within ``xy_tol_m`` of the lower one's in xy,
    ``min_dz_m``-``max_dz_m`` above it, supported by it (a contact from below), and released (no
    finger on any of the stacked objects above the bottom one)."""

    params = {"objects": Param("bodies", "bottom to top; the bottom one may be a fixed plate"),
              "xy_tol_m": Param("number", "horizontal offset allowed between neighbours, m", 0.05, low=0.0),
              "min_dz_m": Param("number", "least height of an object's origin over the one below, m", 0.005),
              "max_dz_m": Param("number", "greatest height of an object's origin over the one below, m", 0.06)}

    @classmethod
    def check(cls, values, scene, path):
        for i, name in enumerate(values["objects"][1:], start=1):
            _dynamic(scene, name, path, f"success.objects[{i}]")
        if values["min_dz_m"] > values["max_dz_m"]:
            raise SpecError(path, "success.min_dz_m", f"{values['min_dz_m']} exceeds max_dz_m {values['max_dz_m']}")

    def evaluate(self, backend):
        names = self.spec["objects"]
        pos = [backend.object_pose(n)[:3, 3] for n in names]
        for lower, upper, p_lo, p_up in zip(names, names[1:], pos, pos[1:]):
            dxy = float(np.linalg.norm(p_up[:2] - p_lo[:2]))
            dz = float(p_up[2] - p_lo[2])
            if dxy > self.spec["xy_tol_m"]:
                return False, f"{upper} is {dxy:.3f} m off {lower} in xy (> {self.spec['xy_tol_m']} m)"
            if not self.spec["min_dz_m"] <= dz <= self.spec["max_dz_m"]:
                return False, (f"{upper} is {dz:+.3f} m above {lower} (not within [{self.spec['min_dz_m']}, "
                               f"{self.spec['max_dz_m']}] m)")
        for lower, upper in zip(names, names[1:]):
            if why := _not_released(backend, upper):
                return False, why
            if lower not in _supports(backend, upper):
                return False, f"{upper} is over {lower} but not resting on it"
        return True, f"{' on '.join(reversed(names))}: stacked and released"


@register_predicate("placed_on")
class PlacedOn(_OnSurface):
    """The object stands on ``surface``: its origin (the bottom centre of every kind) over the surface
    rectangle and within ``height_tol_m`` of its plane, upright within ``upright_deg``, resting on the
    surface's body (a contact from below), released (no finger on it) and still (moved less than
    1 mm per control step) for the last ``still_steps`` steps."""

    params = {"object": Param("body", "the object to place"),
              "surface": Param("surface", "where it must stand, as body/surface, e.g. shelf/board_1"),
              "upright_deg": Param("number", "largest tilt of the object's z axis from the vertical, deg", 10.0,
                                   low=0.0, high=90.0),
              "height_tol_m": Param("number", "largest height of its origin above or below the surface, m", 0.02,
                                    low=0.0),
              "still_steps": Param("count", "control steps it must have been still for", 10, low=0, high=10_000)}
    still_m: ClassVar[float] = 1e-3

    def reset(self, backend):
        self._last: np.ndarray | None = None
        self._still = 0
        super().reset(backend)

    def evaluate(self, backend):
        name = self.spec["object"]
        T_obj = backend.object_pose(name)
        moved = np.inf if self._last is None else float(np.linalg.norm(T_obj[:3, 3] - self._last))
        self._last = T_obj[:3, 3].copy()
        self._still = self._still + 1 if moved < self.still_m else 0
        x, y, z = self.in_surface(backend, T_obj[:3, 3])
        where = f"{name} at ({x:+.3f}, {y:+.3f}, {z:+.3f}) m on {self.spec['surface']}"
        if not self.over(x, y):
            return False, f"{where}: off the {2 * self._half[0]:.2f} x {2 * self._half[1]:.2f} m surface"
        tilt = math.degrees(math.acos(float(np.clip(T_obj[2, 2], -1.0, 1.0))))
        if tilt > self.spec["upright_deg"]:
            return False, f"{where}: tilted {tilt:.0f} deg (> {self.spec['upright_deg']:.0f})"
        if abs(z) > self.spec["height_tol_m"]:
            return False, f"{where}: not on the surface's plane (within {self.spec['height_tol_m']} m)"
        if why := _not_released(backend, name):
            return False, f"{where}: {why}"
        if self._body not in _supports(backend, name):
            return False, f"{where}: not resting on {self._body}"
        if self._still < self.spec["still_steps"]:
            return False, f"{where}: still for {self._still} of {self.spec['still_steps']} steps"
        return True, f"{where}: upright ({tilt:.0f} deg), released and still"


@register_predicate("dust_removed")
class DustRemoved(SuccessChecker):
    """At least ``fraction`` of ``count`` dust markers on ``object``'s floor, within ``radius_m`` of
    its centre, were wiped by ``tool``'s bristles scrubbing: pressing on the floor and moving along
    it (see :mod:`momagen.taskspec.dust`)."""

    params = {"object": Param("body", "the container with the dust (the pan)"),
              "tool": Param("body", "the tool whose lowest shape wipes the dust (the brush)"),
              "count": Param("count", "number of dust markers", low=1, high=10_000),
              "radius_m": Param("number", "radius of the dusty disc around the container's origin, m", low=0.0),
              "fraction": Param("number", "fraction of markers that must be removed", low=0.0, high=1.0)}

    def __init__(self, spec):
        super().__init__(spec)
        self._dust: Dust | None = None

    @classmethod
    def check(cls, values, scene, path):
        if values["object"] == values["tool"]:
            raise SpecError(path, "success.tool", "the tool must be another body than the object")
        _dynamic(scene, values["tool"], path, "success.tool")
        radius = scene.body(values["object"]).params.get("radius")
        if isinstance(radius, (int, float)) and values["radius_m"] > radius:
            raise SpecError(path, "success.radius_m", f"{values['radius_m']} m is larger than the radius of "
                                                      f"'{values['object']}' ({radius} m)")

    def reset(self, backend):
        scene = backend.scene
        self._dust = Dust(scene.body(self.spec["object"]), scene.body(self.spec["tool"]), self.spec["count"],
                          self.spec["radius_m"])
        super().reset(backend)

    @property
    def dust_state(self):
        return self._dust.state if self._dust else None

    def evaluate(self, backend):
        assert self._dust is not None, "reset() first"
        tool, pan = self.spec["tool"], self.spec["object"]
        touching = [(c.position, c.normal_force) for c in backend.contacts(body_a=tool, body_b=pan)]
        self._dust.update(backend.object_pose(pan), backend.object_pose(tool), touching)
        s = self._dust.state
        ok = s.fraction_removed >= self.spec["fraction"]
        return ok, (f"{s.removed_count}/{s.count} dust markers removed ({s.fraction_removed:.2f} "
                    f"{'>=' if ok else '<'} {self.spec['fraction']:.2f})")
