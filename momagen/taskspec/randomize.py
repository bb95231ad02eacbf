"""Domain randomisation: the levels D0, D1, D2 of a task as data, and a seeded scene sampler.

A task file gives each level (see ``tasks/*/task.yaml``)::

    D0: {objects: {cup: {shift_m: 0.15, yaw_deg: 15}}}                  # around the default, same surface
    D1: {objects: {cup: {surface: dining_table/top, yaw_deg: 180}}}     # anywhere on a surface
    D2:
      extends: D1                                                      # D1's object rules
      floor_obstacles: {count: [1, 4], distance_m: [0.1, 1.0], near: cup, kinds: [chair, box, plant_pot, bin]}
      clutter: {count: [1, 3], within_m: 0.4, near: cup, kinds: [bottle, book, box]}

Any level may have ``objects``, ``floor_obstacles`` and ``clutter``; a task object without a rule
stays where the task puts it; ``extends`` copies another level's object rules, which the level's
own ``objects`` override one by one. What each rule samples (lengths in m, offsets and yaws in the
frame of the surface, uniform distributions throughout):

* ``shift_m``: the centre within ``at +- shift_m`` in x and y, the yaw within ``default +- yaw_deg``,
  on the object's default surface (where the default pose overhangs the surface rectangle, as the
  frying pan's handle does, only the part of that window that keeps it on the surface is used);
* ``surface``: the centre anywhere on that surface, the yaw within ``default +- yaw_deg``. An object
  is *on* a surface when the bounding rectangle of its colliding shapes, at its yaw, lies inside the
  surface rectangle (which keeps a margin from the furniture's edge). The rectangle depends on the
  yaw because a disc of the footprint radius would not fit: the frying pan is 0.43 m long with its
  handle and the countertop 0.54 m deep;
* ``floor_obstacles``: ``count`` bodies (an integer in [lo, hi]) of kinds drawn from ``kinds``, sizes
  jittered by +-10 %, any yaw, on the floor at an offset (world x, y) from the ``near`` object with
  ``lo <= max(|dx|, |dy|) <= hi`` for ``distance_m = [lo, hi]``;
* ``clutter``: ``count`` bodies on the ``near`` object's surface within ``+-within_m`` of it in x and y,
  at least 3 cm from every task object so the task stays solvable.

Each body gets :data:`PLACE_ATTEMPTS` draws; a candidate scene is rejected when a body cannot be
placed without interpenetrating another (python-fcl on the shapes; bodies are placed
:data:`LIFT_M` above their support so that resting on it is no contact), when floor obstacles
leave the robot's base (a disc of its footprint radius + 5 cm on a 5 cm grid, :class:`FloorGrid`)
no way from its start to a standing pose of every task object (within :data:`STANDING_REACH_M`, or
one cell further than the furniture alone allows), or, when a simulator backend is given, when
anything moves more than 1 cm while the scene settles for 0.5 s. :class:`SceneSampler` yields
candidates and rejections; :func:`sample_scene` takes the first valid one of ``max_tries`` or
raises :class:`RandomizationError` with the rejections counted by reason. Every draw comes from
the ``numpy.random.Generator`` passed in, in a fixed order, so a seed fixes the scene.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from itertools import islice

import fcl
import numpy as np
from scipy import ndimage

from momagen.errors import MomagenError, UnknownNameError
from momagen.sim_backends.base import SimBackend
from momagen.taskspec.levels import (
    Clutter,
    FloorObstacles,
    Footprint,
    LevelSpec,
    ObjectPlacement,
    ObjectRule,
    SurfaceRef,
    default_placement,
    placement_region,
)
from momagen.taskspec.task import TaskSpec
from momagen.world.assets import KINDS, build_body
from momagen.world.bodies import BodySpec
from momagen.world.geometry import T_from_xyz_rpy, wrap_angle
from momagen.world.scene import SceneSpec

LIFT_M = 0.0015
"""Height (m) above its support at which a body is placed: resting contact is not interpenetration."""
SIZE_JITTER = 0.1
"""Obstacle and clutter sizes are their kind's defaults times a factor uniform in 1 +- this."""
TASK_OBJECT_MARGIN_M = 0.03
"""Clutter keeps at least this distance (m) from every task object, so that grasps stay free."""
BODY_GAP_M = 0.005
"""Obstacles keep at least this distance (m) from each other and from task objects."""
GRID_M = 0.05
"""Cell size (m) of the base reachability grid."""
BASE_CLEARANCE_M = 0.05
"""The reachability grid inflates everything by the base footprint radius plus this (m)."""
STANDING_REACH_M = 0.9
"""A base centre within this horizontal distance (m) of an object counts as a standing pose for it."""
SETTLE_S = 0.5
SETTLE_TOLERANCE_M = 0.01
"""Largest displacement (m) of any corner of a body's bounding box while it settles."""
PLACE_ATTEMPTS = 20
"""Draws per body inside one candidate before the candidate is rejected."""
CENTRE_DRAWS = 200
"""Floor obstacles: draws of a centre (cheap: its cell must not lie inside furniture) per body."""
FLOOR_TOP_Z_M = 0.01
REJECTION_REASONS = ("object off surface", "object overlap", "obstacle overlap", "no path for the base",
                     "clutter overlap", "unstable")
_JITTERED = ("size", "seat", "back", "radius", "height", "foliage")
_CREQ = fcl.CollisionRequest()
_DREQ = fcl.DistanceRequest()


class RandomizationError(MomagenError):
    """No valid scene of a task and level within the budget of tries."""

    def __init__(self, task: str, level: str, tries: int, rejections: Mapping[str, int], last: str) -> None:
        self.task, self.level, self.tries, self.rejections = task, level, tries, dict(rejections)
        counts = ", ".join(f"{n} {reason}" for reason, n in sorted(rejections.items(), key=lambda kv: -kv[1]))
        super().__init__(f"task '{task}', level {level}: no valid scene after {tries} tries ({counts}); "
                         f"last rejection: {last}")


# --- collision checks on the shapes -------------------------------------------------------------

class _Shapes:
    """A body's colliding shapes at a pose: world AABBs (S, 3) and python-fcl objects made on demand."""

    def __init__(self, body: BodySpec) -> None:
        shapes = [s for s in body.shapes if s.collide]
        self.name = body.name
        self._shapes = shapes
        T_world = body.T_world_body @ np.array([s.T_body_shape for s in shapes]).reshape(-1, 4, 4)
        half = np.array([np.asarray(s.size) / 2 if s.kind == "box" else
                         (s.size[0], s.size[0], s.size[1] / 2) if s.kind == "cylinder" else (0.0, 0.0, 0.0)
                         for s in shapes]).reshape(-1, 3)
        radius = np.array([s.size[0] if s.kind == "sphere" else 0.0 for s in shapes])[:, None]
        e = (np.abs(T_world[:, :3, :3]) @ half[:, :, None])[:, :, 0] + radius
        self._T = T_world
        self.lo, self.hi = T_world[:, :3, 3] - e, T_world[:, :3, 3] + e
        self.body_lo, self.body_hi = self.lo.min(0, initial=np.inf), self.hi.max(0, initial=-np.inf)
        self._objs: dict[int, fcl.CollisionObject] = {}

    def obj(self, i: int) -> fcl.CollisionObject:
        if i not in self._objs:
            s = self._shapes[i]
            geom = fcl.Box(*s.size) if s.kind == "box" else fcl.Cylinder(*s.size) if s.kind == "cylinder" \
                else fcl.Sphere(s.size[0])
            self._objs[i] = fcl.CollisionObject(geom, fcl.Transform(self._T[i, :3, :3], self._T[i, :3, 3]))
        return self._objs[i]


def _closer_than(a: _Shapes, b: _Shapes, gap_m: float = 0.0) -> bool:
    """True if ``a`` and ``b`` interpenetrate or, for ``gap_m`` > 0, are less than ``gap_m`` apart."""
    if np.any(a.body_lo - gap_m > b.body_hi) or np.any(b.body_lo - gap_m > a.body_hi):
        return False
    near = ((a.lo[:, None] - gap_m <= b.hi[None]) & (b.lo[None] - gap_m <= a.hi[:, None])).all(2)
    for i, j in zip(*np.nonzero(near)):
        oa, ob = a.obj(int(i)), b.obj(int(j))
        if fcl.collide(oa, ob, _CREQ, fcl.CollisionResult()):
            return True
        if gap_m > 0 and fcl.distance(oa, ob, _DREQ, fcl.DistanceResult()) < gap_m:
            return True
    return False


def _floor_like(body: BodySpec) -> bool:
    return body.category == "structure" and _Shapes(body).body_hi[2] <= FLOOR_TOP_Z_M


# --- where the base can go ----------------------------------------------------------------------

class FloorGrid:
    """Cells of a ``resolution_m`` grid over the floor where a disc of ``radius_m`` (the base plus a
    clearance) touches no body seen from above; reachability is 4-connected flood fill over them.
    Cell (i, j) has its centre at ``lo_xy + (i + 0.5, j + 0.5) * resolution_m`` (world, m)."""

    def __init__(self, scene: SceneSpec, radius_m: float, resolution_m: float = GRID_M) -> None:
        floors = [b for b in scene.bodies if b.is_static and _floor_like(b)]
        if not floors:
            raise MomagenError("the scene has no floor (a structure body whose top is at z <= 0.01 m)")
        shapes = _Shapes(floors[0])
        self.lo_xy, self.hi_xy = shapes.body_lo[:2], shapes.body_hi[:2]
        self.floor_z = float(shapes.body_hi[2])
        self.radius_m, self.resolution_m = float(radius_m), float(resolution_m)
        n = np.maximum(np.floor((self.hi_xy - self.lo_xy) / resolution_m).astype(int), 1)
        self.blocked = np.zeros((int(n[0]), int(n[1])), dtype=bool)
        for body in scene.bodies:
            if body.is_static and not _floor_like(body):
                self.add_body(body)

    def copy(self) -> FloorGrid:
        out = object.__new__(FloorGrid)
        out.__dict__.update(self.__dict__)
        out.blocked = self.blocked.copy()
        return out

    def cell(self, xy: Sequence[float]) -> tuple[int, int]:
        """Index of the cell holding ``xy``, clamped to the grid."""
        ij = np.floor((np.asarray(xy, float)[:2] - self.lo_xy) / self.resolution_m).astype(int)
        i, j = np.clip(ij, 0, np.array(self.blocked.shape) - 1)
        return int(i), int(j)

    def _window(self, lo_xy: np.ndarray, hi_xy: np.ndarray) -> tuple[slice, slice, np.ndarray, np.ndarray]:
        """Cells whose centres may lie in the box [lo, hi] (world m), and those centres' x (I, 1) and y (1, J)."""
        i0, j0 = np.maximum(np.floor((lo_xy - self.lo_xy) / self.resolution_m - 0.5).astype(int), 0)
        i1, j1 = np.maximum(np.minimum(np.ceil((hi_xy - self.lo_xy) / self.resolution_m).astype(int),
                                       self.blocked.shape), (i0, j0))
        xs = self.lo_xy[0] + (np.arange(i0, i1) + 0.5) * self.resolution_m
        ys = self.lo_xy[1] + (np.arange(j0, j1) + 0.5) * self.resolution_m
        return slice(i0, i1), slice(j0, j1), xs[:, None], ys[None, :]

    def add_body(self, body: BodySpec) -> None:
        """Block the cells where the disc would touch ``body``'s colliding shapes seen from above: upright
        cylinders and spheres as discs, boxes turned about z as rectangles, anything tilted as its
        bounding rectangle."""
        rects, discs = [], []  # (cx, cy, half x, half y, yaw) and (cx, cy, radius)
        for s in body.shapes:
            if not s.collide:
                continue
            T = body.T_world_body @ s.T_body_shape
            upright = abs(T[2, 2]) > 1 - 1e-9
            if s.kind != "box" and upright:
                discs.append((T[0, 3], T[1, 3], s.size[0]))
            elif s.kind == "box" and upright:
                rects.append((T[0, 3], T[1, 3], s.size[0] / 2, s.size[1] / 2, math.atan2(T[1, 0], T[0, 0])))
            else:
                one = _Shapes(BodySpec("_", "_", (replace(s, T_body_shape=T),), np.eye(4)))
                c, h = (one.hi[0] + one.lo[0]) / 2, (one.hi[0] - one.lo[0]) / 2
                rects.append((c[0], c[1], h[0], h[1], 0.0))
        if not rects and not discs:
            return
        R, D = np.array(rects, float).reshape(-1, 5), np.array(discs, float).reshape(-1, 3)
        cos, sin = np.cos(R[:, 4]), np.sin(R[:, 4])
        ext = np.concatenate([np.stack([np.abs(cos) * R[:, 2] + np.abs(sin) * R[:, 3],
                                        np.abs(sin) * R[:, 2] + np.abs(cos) * R[:, 3]], 1), D[:, 2:].repeat(2, 1)])
        centres = np.concatenate([R[:, :2], D[:, :2]])
        r = self.radius_m
        si, sj, xs, ys = self._window((centres - ext).min(0) - r, (centres + ext).max(0) + r)
        hit = np.zeros((xs.shape[0], ys.shape[1]), dtype=bool)
        if len(R):
            dx, dy = xs[None] - R[:, 0, None, None], ys[None] - R[:, 1, None, None]
            u = np.abs(cos[:, None, None] * dx + sin[:, None, None] * dy) - R[:, 2, None, None]
            v = np.abs(-sin[:, None, None] * dx + cos[:, None, None] * dy) - R[:, 3, None, None]
            hit |= (np.hypot(np.maximum(u, 0.0), np.maximum(v, 0.0)) < r).any(0)
        if len(D):
            hit |= (np.hypot(xs[None] - D[:, 0, None, None], ys[None] - D[:, 1, None, None])
                    < D[:, 2, None, None] + r).any(0)
        self.blocked[si, sj] |= hit

    def free(self, xy: Sequence[float]) -> bool:
        """Whether the disc centred in the cell of ``xy`` is clear (False off the grid)."""
        ij = np.floor((np.asarray(xy, float)[:2] - self.lo_xy) / self.resolution_m).astype(int)
        return bool(np.all(ij >= 0) and np.all(ij < self.blocked.shape) and not self.blocked[ij[0], ij[1]])

    def reachable_cells(self, start_xy: Sequence[float]) -> np.ndarray:
        """(I, J) bool: the free cells connected to the cell of ``start_xy`` (none if it is blocked)."""
        if not self.free(start_xy):
            return np.zeros_like(self.blocked)
        labels, _ = ndimage.label(~self.blocked)
        return labels == labels[self.cell(start_xy)]

    def distance_to_reachable(self, start_xy: Sequence[float]) -> np.ndarray:
        """(I, J): distance (m) from each cell centre to the nearest cell centre reachable from ``start_xy``."""
        reach = self.reachable_cells(start_xy)
        if not reach.any():
            return np.full(self.blocked.shape, np.inf)
        return ndimage.distance_transform_edt(~reach) * self.resolution_m

    def reachable(self, start_xy: Sequence[float], targets_xy: Sequence[Sequence[float]],
                  reach_m: float | Sequence[float] = STANDING_REACH_M) -> bool:
        """Whether free cells within ``reach_m`` (one value, or one per target) of every target can be
        reached from the cell of ``start_xy``."""
        cells = self.reachable_cells(start_xy)
        if not cells.any():
            return False
        for t, reach in zip(targets_xy, np.broadcast_to(np.asarray(reach_m, float), (len(targets_xy),))):
            t = np.asarray(t, float)[:2]
            si, sj, xs, ys = self._window(t - reach, t + reach)
            if not np.any(cells[si, sj] & (np.hypot(xs - t[0], ys - t[1]) <= reach)):
                return False
        return True


# --- the sampler --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Rejection:
    """Why a candidate scene was dropped: ``reason`` is one of :data:`REJECTION_REASONS`."""

    reason: str
    detail: str


@dataclass(frozen=True)
class SceneSample:
    """A sampled scene and what was sampled for it.

    ``placements``: every task object standing on a surface, as placed (before settling);
    ``obstacles``/``clutter``: names of the added bodies; ``tries``: candidates drawn, this one
    included; ``rejections``: the earlier candidates counted by reason; ``settle_motion_m``: the
    largest displacement of a dynamic body while settling (None when not settled)."""

    scene: SceneSpec
    task: str
    level: str
    placements: dict[str, ObjectPlacement]
    obstacles: tuple[str, ...] = ()
    clutter: tuple[str, ...] = ()
    tries: int = 1
    rejections: dict[str, int] = field(default_factory=dict)
    settle_motion_m: float | None = None


@dataclass(frozen=True, eq=False)
class _BaseRoom:
    """Where the base can be among the furniture alone (``grid``), the distance (m) from each cell to
    the cells reachable from the start, and the cells whose centre lies inside furniture (``occupied``)."""

    grid: FloorGrid
    distance_m: np.ndarray
    occupied: FloorGrid


class SceneSampler:
    """Samples scenes of one task at one level; build once, then draw many (the checks of the static
    furniture are set up here)."""

    def __init__(self, task: TaskSpec, level: str) -> None:
        if level not in task.randomization:
            raise UnknownNameError("randomization level", level, task.randomization)
        self.task, self.level = task, level
        self.spec: LevelSpec = task.randomization[level]
        scene = task.scene
        self._static = [_Shapes(b) for b in scene.bodies if b.is_static and not _floor_like(b)]
        self._static_lo = np.array([s.body_lo for s in self._static]).reshape(-1, 3)
        self._static_hi = np.array([s.body_hi for s in self._static]).reshape(-1, 3)
        self._footprints = {name: Footprint.of(scene.body(name)) for name in task.objects}
        self._defaults = {name: default_placement(scene, name) for name in task.objects}
        self._surfaces: dict[str, np.ndarray] = {}
        self._start_xy = np.asarray(scene.robot_base_xyyaw[:2], float)
        self._room: _BaseRoom | None = None
        if self.spec.floor_obstacles is not None:
            self._base_room()

    def _base_room(self) -> _BaseRoom:
        if self._room is None:
            radius = self.task.robot.base_footprint_radius + BASE_CLEARANCE_M
            grid = FloorGrid(self.task.scene, radius)
            if not grid.free(self._start_xy):
                raise MomagenError(f"task '{self.task.name}': the robot start {tuple(self._start_xy)} leaves no room "
                                   f"for a base of radius {radius:.2f} m")
            self._room = _BaseRoom(grid, grid.distance_to_reachable(self._start_xy), FloorGrid(self.task.scene, 1e-6))
        return self._room

    def standing_reach(self, xy: Sequence[float]) -> float:
        """How close (m) to ``xy`` the base must be able to get: :data:`STANDING_REACH_M`, or, where the
        furniture alone keeps the base further away, that distance plus one grid cell (obstacles may
        not push the standing pose further than that)."""
        room = self._base_room()
        # the distance map is between cell centres: add half a cell diagonal for xy inside its cell
        slack = (1.0 + math.sqrt(0.5)) * room.grid.resolution_m
        return max(STANDING_REACH_M, float(room.distance_m[room.grid.cell(xy)]) + slack)

    def base_reachable(self, scene: SceneSpec) -> bool:
        """Whether the base can still drive from its start to a standing pose of every task object in
        ``scene`` (a sample of this task), with the bodies on its floor that are not task objects as
        obstacles."""
        grid = self._base_room().grid.copy()
        for body in scene.bodies:
            if not body.is_static and body.name not in self.task.objects and \
                    _Shapes(body).body_lo[2] <= grid.floor_z + 0.01:
                grid.add_body(body)
        targets = [scene.body(n).T_world_body[:2, 3] for n in self.task.objects]
        return grid.reachable(self._start_xy, targets, [self.standing_reach(t) for t in targets])

    def sample(self, rng: np.random.Generator, max_tries: int = 50, backend: SimBackend | None = None) -> SceneSample:
        """The first valid candidate of at most ``max_tries``, or :class:`RandomizationError`."""
        counts: Counter[str] = Counter()
        last = "none"
        for tries, candidate in enumerate(islice(self.candidates(rng, backend), max_tries), 1):
            if isinstance(candidate, Rejection):
                counts[candidate.reason] += 1
                last = f"{candidate.reason} ({candidate.detail})"
                continue
            return replace(candidate, tries=tries, rejections=dict(counts))
        raise RandomizationError(self.task.name, self.level, max_tries, counts, last)

    def candidates(self, rng: np.random.Generator,
                   backend: SimBackend | None = None) -> Iterator[SceneSample | Rejection]:
        """Endless candidates, each a valid :class:`SceneSample` or a :class:`Rejection`; with a
        ``backend``, valid ones are settled in it (it must simulate ``task.robot``)."""
        if backend is not None and backend.robot.name != self.task.robot.name:
            raise ValueError(f"backend simulates robot '{backend.robot.name}', task '{self.task.name}' needs "
                             f"'{self.task.robot.name}'")
        while True:
            candidate = self._candidate(rng)
            if backend is not None and isinstance(candidate, SceneSample):
                candidate = self.settle(candidate, backend)
            yield candidate

    # --- one candidate -----------------------------------------------------------------------

    def _T_world_surface(self, ref: SurfaceRef) -> np.ndarray:
        key = str(ref)
        if key not in self._surfaces:
            self._surfaces[key] = ref.T_world_surface(self.task.scene)
        return self._surfaces[key]

    def _collides(self, shapes: _Shapes, placed: list[_Shapes], gap_m: float,
                  gaps: Mapping[str, float] | None = None) -> bool:
        """Whether ``shapes`` hits the furniture or comes within ``gap_m`` (``gaps[name]``) of a placed body."""
        gaps = gaps or {}
        near = np.flatnonzero(((self._static_lo <= shapes.body_hi) & (shapes.body_lo <= self._static_hi)).all(1))
        return any(_closer_than(shapes, self._static[k]) for k in near.tolist()) or any(
            _closer_than(shapes, p, gaps.get(p.name, gap_m)) for p in placed)

    def _candidate(self, rng: np.random.Generator) -> SceneSample | Rejection:
        task, spec = self.task, self.spec
        bodies = {b.name: b for b in task.scene.bodies}
        placements = {n: p for n, p in self._defaults.items() if p is not None and n not in spec.objects}
        placed = [_Shapes(bodies[n]) for n in task.objects if n not in spec.objects]
        for name, rule in spec.objects.items():
            result = self._place_object(rng, bodies[name], rule, placed)
            if isinstance(result, Rejection):
                return result
            bodies[name], placements[name] = result
            placed.append(_Shapes(bodies[name]))
        obstacles: list[BodySpec] = []
        if spec.floor_obstacles is not None:
            result = self._place_floor_obstacles(rng, spec.floor_obstacles, bodies, placed)
            if isinstance(result, Rejection):
                return result
            obstacles = result
        clutter: list[BodySpec] = []
        if spec.clutter is not None:
            result = self._place_clutter(rng, spec.clutter, bodies, placements, placed)
            if isinstance(result, Rejection):
                return result
            clutter = result
        scene = replace(task.scene, bodies=tuple(bodies.values()) + tuple(obstacles) + tuple(clutter))
        return SceneSample(scene, task.name, self.level, placements, tuple(b.name for b in obstacles),
                           tuple(b.name for b in clutter))

    def _place_object(self, rng: np.random.Generator, body: BodySpec, rule: ObjectRule,
                      placed: list[_Shapes]) -> tuple[BodySpec, ObjectPlacement] | Rejection:
        reason = "object off surface"
        T_world_surface = self._T_world_surface(rule.surface)
        for _ in range(PLACE_ATTEMPTS):
            yaw = float(wrap_angle(rule.yaw_rad + rng.uniform(-rule.yaw_range_rad, rule.yaw_range_rad)))
            region = placement_region(rule, self._footprints[body.name], yaw)
            if region is None:
                continue
            x, y = rng.uniform(*region)
            moved = body.with_pose(T_world_surface @ T_from_xyz_rpy((x, y, LIFT_M), (0.0, 0.0, yaw)))
            if not self._collides(_Shapes(moved), placed, 0.0):
                return moved, ObjectPlacement(rule.surface, (float(x), float(y)), yaw)
            reason = "object overlap"
        return Rejection(reason, f"{body.name} on {rule.surface}")

    def _place_floor_obstacles(self, rng: np.random.Generator, rule: FloorObstacles, bodies: dict[str, BodySpec],
                               placed: list[_Shapes]) -> list[BodySpec] | Rejection:
        room = self._base_room()
        grid = room.grid.copy()
        targets = [bodies[n].T_world_body[:2, 3] for n in self.task.objects]
        reach = [self.standing_reach(t) for t in targets]
        near_xy = bodies[rule.near].T_world_body[:2, 3]
        lo, hi = rule.distance_m
        out = []
        for i in range(int(rng.integers(rule.count[0], rule.count[1] + 1))):
            reason, attempts, found = "obstacle overlap", 0, None
            for _ in range(CENTRE_DRAWS):
                # uniform offset in the square annulus lo <= max(|dx|, |dy|) <= hi; centres inside the
                # furniture are dropped before the costly checks
                d = rng.uniform(-hi, hi, size=2)
                if np.abs(d).max() < lo or not room.occupied.free(near_xy + d):
                    continue
                attempts += 1
                if attempts > PLACE_ATTEMPTS:
                    break
                body = _jittered_body(rng, f"obstacle_{i}", rule.kinds)
                yaw = rng.uniform(-math.pi, math.pi)
                body = body.with_pose(T_from_xyz_rpy((*(near_xy + d), grid.floor_z + LIFT_M), (0.0, 0.0, yaw)))
                shapes = _Shapes(body)
                if np.any(shapes.body_lo[:2] < grid.lo_xy) or np.any(shapes.body_hi[:2] > grid.hi_xy) or \
                        self._collides(shapes, placed, BODY_GAP_M):
                    reason = "obstacle overlap"
                    continue
                trial = grid.copy()
                trial.add_body(body)
                if trial.reachable(self._start_xy, targets, reach):
                    found = body, shapes, trial
                    break
                reason = "no path for the base"
            if found is None:
                return Rejection(reason, f"obstacle_{i} near {rule.near}")
            body, shapes, grid = found
            out.append(body)
            placed.append(shapes)
        return out

    def _place_clutter(self, rng: np.random.Generator, rule: Clutter, bodies: dict[str, BodySpec],
                       placements: dict[str, ObjectPlacement], placed: list[_Shapes]) -> list[BodySpec] | Rejection:
        near = placements.get(rule.near)
        if near is None:
            return Rejection("clutter overlap", f"{rule.near} stands on no surface")
        T_world_surface = self._T_world_surface(near.surface)
        gaps = {n: TASK_OBJECT_MARGIN_M for n in self.task.objects}
        out = []
        for i in range(int(rng.integers(rule.count[0], rule.count[1] + 1))):
            for _ in range(PLACE_ATTEMPTS):
                body = _jittered_body(rng, f"clutter_{i}", rule.kinds)
                yaw = rng.uniform(-math.pi, math.pi)
                region = placement_region(ObjectRule(near.surface, near.at, rule.within_m, 0.0, 0.0), Footprint.of(body), yaw)
                if region is None:
                    continue
                x, y = rng.uniform(*region)
                body = body.with_pose(T_world_surface @ T_from_xyz_rpy((x, y, LIFT_M), (0.0, 0.0, yaw)))
                shapes = _Shapes(body)
                if not self._collides(shapes, placed, BODY_GAP_M, gaps):
                    break
            else:
                return Rejection("clutter overlap", f"clutter_{i} on {near.surface} near {rule.near}")
            out.append(body)
            placed.append(shapes)
        return out

    def settle(self, sample: SceneSample, backend: SimBackend) -> SceneSample | Rejection:
        """Let the scene rest for :data:`SETTLE_S` with the robot holding its start; reject it if any
        corner of a dynamic body's bounding box moves more than :data:`SETTLE_TOLERANCE_M`, else return
        it with the settled poses. The backend is left with the sample's scene loaded."""
        scene, robot = sample.scene, self.task.robot
        backend.load_scene(scene)
        action = robot.action_from_q(robot.keyframe_q(scene.robot_keyframe, scene.robot_base_xyyaw))
        for _ in range(max(1, round(SETTLE_S / backend.control_dt))):
            backend.step(action)
        bodies, worst, who = [], 0.0, ""
        for b in scene.bodies:
            if b.is_static:
                bodies.append(b)
                continue
            T = backend.object_pose(b.name)
            moved = _displacement(b, T)
            if moved > worst:
                worst, who = moved, b.name
            bodies.append(b.with_pose(T))
        if worst > SETTLE_TOLERANCE_M:
            return Rejection("unstable", f"{who} moved {100 * worst:.1f} cm while settling")
        return replace(sample, scene=replace(scene, bodies=tuple(bodies)), settle_motion_m=worst)


def _jittered_body(rng: np.random.Generator, name: str, kinds: tuple[str, ...]) -> BodySpec:
    """A body of a kind drawn from ``kinds``, its size parameters scaled by factors in 1 +- SIZE_JITTER."""
    kind = kinds[int(rng.integers(len(kinds)))]
    params = {}
    for key, value in KINDS[kind].defaults.items():
        if key in _JITTERED:
            scale = rng.uniform(1 - SIZE_JITTER, 1 + SIZE_JITTER, size=np.shape(value))
            params[key] = (np.asarray(value, float) * scale).tolist() if isinstance(value, list) \
                else value * float(scale)
    return build_body(name, kind, np.eye(4), params)


def _displacement(body: BodySpec, T_world_body: np.ndarray) -> float:
    """Largest distance (m) any corner of the body's bounding box moves from its pose to ``T_world_body``."""
    shapes = _Shapes(body.with_pose(np.eye(4)))
    lo, hi = shapes.body_lo, shapes.body_hi
    corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return float(np.linalg.norm(((T_world_body - body.T_world_body) @ corners.T)[:3], axis=0).max())


def sample_scene(task: TaskSpec, level: str, rng: np.random.Generator, max_tries: int = 50,
                 backend: SimBackend | None = None) -> SceneSample:
    """One valid scene of ``task`` at ``level`` (D0, D1, D2), drawn from ``rng``; settled in ``backend``
    if one is given (reuse one backend across samples: each sample reloads its scene). Raises
    :class:`RandomizationError` after ``max_tries`` rejected candidates."""
    return SceneSampler(task, level).sample(rng, max_tries, backend)
