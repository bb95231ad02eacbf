"""Planning-world collision checking, independent of any simulator.

A :class:`CollisionWorld` holds the robot's URDF collision primitives, the collidable shapes of a
:class:`~momagen.world.scene.SceneSpec` (python-fcl objects) and the bodies the grippers hold. Queries take
a full ``q`` in :attr:`RobotSpec.joint_names` order (base x, y in m, yaw in rad included); poses are
4x4 world-frame transforms, lengths in m. Floor-like structure (a ``structure`` shape whose top is
below z = 0.01 m) is never checked.

The fast path, as measured on the 2-core machine: one :func:`pinocchio.computeStaticRegressor` call
(~3 us) gives every joint frame as a 3 x 4n matrix ``S`` (over the total mass), so the centres of all
primitives are one matmul (reading ~30 placements from Python costs ~2 us each); the broadphase is
numpy on bounding spheres (self pairs by one more matmul, the scene by a voxel grid of distance
bounds); candidates go to an exact narrowphase. Robot-robot pairs use pinocchio's own coal geometry
(the FCL fork it is built with), placed in one C++ call: ~6 us per query for the ~7 pairs that are
always near (upper arm vs chest) against ~50 us when moving python-fcl objects (~2.5 us each). Every
pair involving the scene or a held body uses python-fcl.
"""

from __future__ import annotations

import functools
import math
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from itertools import combinations
from typing import Any

import fcl
import numpy as np
import pinocchio as pin

from momagen.errors import SpecError, UnknownNameError
from momagen.world.bodies import BodySpec
from momagen.world.robot import RobotSpec
from momagen.world.scene import SceneSpec

FLOOR_TOP_Z_M = 0.01
GRID_CELL_M = 0.1
GRID_MAX_CELLS = 2_000_000
Pair = tuple[str, str]


@dataclass(frozen=True)
class CollisionReport:
    """Every colliding pair at one configuration, each unordered pair once, sorted.

    ``self_pairs``: (link, link), names sorted; ``scene_pairs``: (robot link, scene body);
    ``attached_pairs``: (held body, robot link or scene body or other held body).
    """

    self_pairs: tuple[Pair, ...] = ()
    scene_pairs: tuple[Pair, ...] = ()
    attached_pairs: tuple[Pair, ...] = ()

    @property
    def in_collision(self) -> bool:
        return bool(self.self_pairs or self.scene_pairs or self.attached_pairs)

    def __bool__(self) -> bool:
        return self.in_collision

    def involves(self, a: str, b: str) -> bool:
        """Whether names ``a`` and ``b`` (links or bodies, either order) collide with each other."""
        return any({a, b} == set(p) for p in self.self_pairs + self.scene_pairs + self.attached_pairs)


@dataclass
class _Prim:
    """One primitive. Moving ones (robot geometry, held shapes) are rigid in pinocchio joint ``joint``
    at ``T_local``; static ones (scene shapes) in their body at ``T_local``, with world AABB lo/hi."""

    owner: str  # link or body name
    obj: fcl.CollisionObject
    half: np.ndarray  # (3,) half extents of a box bounding the shape in its frame, grown by ``radius``
    radius: float
    bound: float  # bounding-sphere radius (m) about the shape's origin
    T_local: np.ndarray
    joint: int = 0
    held_by: str | None = None  # arm side
    lo: np.ndarray = field(default_factory=lambda: np.zeros(3))
    hi: np.ndarray = field(default_factory=lambda: np.zeros(3))


def _prim(owner: str, kind: str, size: tuple[float, ...], pad: float, T_local: np.ndarray, joint: int = 0,
          held_by: str | None = None) -> _Prim:
    """A box/cylinder/sphere primitive (sizes as in :class:`~momagen.world.bodies.Shape`) grown by ``pad`` m."""
    if kind == "box":
        half = np.asarray(size, float) / 2 + pad
        geom, radius, bound = fcl.Box(*(2 * half)), 0.0, float(np.linalg.norm(half))
    elif kind == "cylinder":
        r, h = size[0] + pad, size[1] / 2 + pad
        geom, half, radius, bound = fcl.Cylinder(r, 2 * h), np.array([r, r, h]), 0.0, math.hypot(r, h)
    elif kind == "sphere":
        geom, half, radius, bound = fcl.Sphere(size[0] + pad), np.zeros(3), size[0] + pad, size[0] + pad
    else:
        raise ValueError(f"unsupported collision shape '{kind}'; supported: box, cylinder, sphere")
    return _Prim(owner, fcl.CollisionObject(geom), half, radius, bound, np.asarray(T_local, float), joint, held_by)


def _pose(T: np.ndarray, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"{what} must be a finite 4x4 transform, got shape {T.shape}")
    return T


def _coal_shape(g: Any) -> tuple[str, tuple[float, ...]]:
    """A coal primitive as (kind, size) in :class:`~momagen.world.bodies.Shape` conventions."""
    kind = type(g).__name__.lower()
    if kind == "box":
        return kind, tuple(2 * np.asarray(g.halfSide))
    if kind in ("cylinder", "sphere"):
        return kind, (g.radius, 2 * g.halfLength) if kind == "cylinder" else (g.radius,)
    raise ValueError(f"unsupported URDF collision geometry {kind}; use boxes, cylinders or spheres")


def _adjacent_links(urdf_path: str, geometry_links: set[str]) -> set[frozenset[str]]:
    """Pairs of links with geometry joined by a joint, possibly through links without geometry."""
    graph: dict[str, set[str]] = {}
    for joint in ET.parse(urdf_path).getroot().findall("joint"):
        a, b = joint.find("parent").get("link"), joint.find("child").get("link")  # type: ignore[union-attr]
        graph.setdefault(a, set()).add(b)
        graph.setdefault(b, set()).add(a)
    pairs: set[frozenset[str]] = set()
    for start in geometry_links:
        seen, stack = {start}, list(graph.get(start, ()))
        while stack:
            link = stack.pop()
            if link not in seen:
                seen.add(link)
                if link in geometry_links:
                    pairs.add(frozenset((start, link)))
                else:
                    stack.extend(graph.get(link, ()))
    return pairs


def _min_distance(bound: np.ndarray, distance: Callable[[int], float]) -> float:
    """Exact minimum of ``distance(p)`` over pairs p, visited by increasing lower ``bound[p]`` until the
    bound exceeds the best distance found (branch and bound)."""
    best = math.inf
    for p in np.argsort(bound, kind="stable").tolist():
        if bound[p] >= best:
            break
        best = min(best, float(distance(p)))
    return best


class _AtQ:
    """The moving primitives at one configuration, placed on first use."""

    def __init__(self, world: CollisionWorld, S: np.ndarray) -> None:
        self.world, self.S = world, S
        self.W: np.ndarray | None = None  # (M, 3, 4) world placements [R | t]
        self.placed: set[int] = set()
        self.coal_placed = False

    def obj(self, i: int) -> fcl.CollisionObject:
        """Moving primitive ``i``'s fcl object, placed at this configuration."""
        obj = self.world._moving[i].obj
        if i not in self.placed:
            if self.W is None:
                self.W = self.S.reshape(3, -1, 4).transpose(1, 0, 2)[self.world._J] @ self.world._Q
            obj.setRotation(self.W[i, :, :3])
            obj.setTranslation(self.W[i, :, 3])
            self.placed.add(i)
        return obj

    def coal(self) -> None:
        """Update pinocchio's coal placements (from the joint frames computed with ``S``)."""
        if not self.coal_placed:
            w = self.world
            pin.updateGeometryPlacements(w._model, w._data, w._gmodel, w._gdata)
            self.coal_placed = True


def _timed_query(method: Callable) -> Callable:
    """A query whose wall time is added to the world's ``query_s`` (what generation spends checking)."""
    @functools.wraps(method)
    def timed(self: CollisionWorld, *args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return method(self, *args, **kwargs)
        finally:
            self.query_s += time.perf_counter() - t0
    return timed


class CollisionWorld:
    """Robot + scene + held bodies, with an allowed-collision matrix (ACM) over link and body names.

    ``padding_m`` grows every scene shape (box extents by 2 * padding, cylinder and sphere radii by
    padding), so robot-vs-scene checks keep that margin; self-collision is not padded.
    ``base_margin_m`` grows the base link's shapes alone the same way: the base follows its path
    with a lag that a margin on the hands would turn into unreachable grasps. ``query_s`` is the
    wall time (s) spent in the queries so far.
    """

    def __init__(self, spec: RobotSpec, scene: SceneSpec | None = None, padding_m: float = 0.0,
                 base_margin_m: float = 0.0) -> None:
        self.spec, self.padding_m = spec, float(padding_m)
        self.query_s = 0.0
        urdf = str(spec.urdf_path)
        self._model = pin.buildModelFromUrdf(urdf)
        self._data = self._model.createData()
        if self._model.nq != self._model.nv:
            raise ValueError(f"{urdf}: continuous or multi-DoF joints are not supported by the collision checker")
        self._mass = sum(self._model.inertias[i].mass for i in range(1, self._model.njoints))
        names = spec.joint_names
        index = [(names.index(n), self._model.joints[j].idx_q) for j, n in enumerate(self._model.names) if n in names]
        self._src, self._dst = (np.array(v, dtype=int) for v in zip(*index))
        self._identity = self._model.nq == len(names) and all(s == d for s, d in index)
        self._gmodel = pin.buildGeomFromUrdf(self._model, urdf, pin.COLLISION)
        owners = [self._model.frames[g.parentFrame].name for g in self._gmodel.geometryObjects]
        self._robot = [_prim(owner, *_coal_shape(g.geometry), base_margin_m if owner == spec.base_link else 0.0,
                             g.placement.homogeneous, g.parentJoint)
                       for owner, g in zip(owners, self._gmodel.geometryObjects)]
        if any(p.joint == 0 for p in self._robot):
            raise ValueError(f"{urdf}: collision geometry fixed to the world frame is not supported")
        self._acm = _adjacent_links(urdf, {p.owner for p in self._robot})
        self._acm |= {frozenset(p) for p in spec.collision_ignore}
        self._eef = {}
        for side, arm in spec.arms.items():
            frame = self._model.frames[self._model.getFrameId(arm.eef_frame)]
            self._eef[side] = (frame.parentJoint, frame.placement.homogeneous)
        self._grasping = {side: {arm.palm_link, *arm.finger_links} for side, arm in spec.arms.items()}
        self._bodies: dict[str, BodySpec] = {}
        self._shapes: dict[str, list[_Prim]] = {}
        self._held: dict[str, tuple[str, np.ndarray, list[_Prim]]] = {}
        self._req, self._res = fcl.CollisionRequest(), fcl.CollisionResult()
        self._dreq = fcl.DistanceRequest(enable_signed_distance=True)
        self._last_S: np.ndarray | None = None  # joint frames of the last query
        self._dirty = True
        self._check_regressor()
        if scene is not None:
            self.set_scene(scene)

    # --- scene editing ------------------------------------------------------------------------
    @property
    def body_names(self) -> tuple[str, ...]:
        """Every body of the world, held ones included."""
        return tuple(self._bodies)

    def body(self, name: str) -> BodySpec:
        """Body ``name`` at its current pose (a held body: its pose when it was attached)."""
        self._require_body(name)
        return self._bodies[name]

    def set_scene(self, scene: SceneSpec) -> None:
        """Replace every body by the bodies of ``scene``; the grippers are emptied."""
        self._bodies, self._shapes, self._held, self._dirty = {}, {}, {}, True
        for body in scene.bodies:
            self.add_body(body)

    def add_body(self, body: BodySpec) -> None:
        """Add a body; only its shapes with ``collide`` set are checked."""
        if body.name in self._bodies:
            raise ValueError(f"a body named '{body.name}' is already in the collision world")
        self._bodies[body.name] = body
        self._shapes[body.name] = [_prim(body.name, s.kind, s.size, self.padding_m, s.T_body_shape)
                                   for s in body.shapes if s.collide]
        self._place_body(body.name, body.T_world_body)

    def remove_body(self, name: str) -> None:
        """Remove a body; if a gripper holds it, the grasp is dropped too."""
        self._require_body(name)
        self._held = {side: held for side, held in self._held.items() if held[0] != name}
        del self._bodies[name], self._shapes[name]
        self._dirty = True

    def set_body_pose(self, name: str, T_world_body: np.ndarray) -> None:
        """Move scene body ``name`` to ``T_world_body`` (4x4)."""
        self._require_body(name)
        if any(held[0] == name for held in self._held.values()):
            raise ValueError(f"body '{name}' is held by a gripper; detach it before setting its pose")
        self._place_body(name, T_world_body)

    # --- allowed-collision matrix -------------------------------------------------------------
    def allow(self, a: str, b: str) -> None:
        """Never check names ``a`` and ``b`` (robot links or bodies) against each other."""
        self._acm.add(self._acm_key(a, b))
        self._dirty = True

    def disallow(self, a: str, b: str) -> None:
        """Check ``a`` against ``b`` again, also if allowed by default (adjacent or spec-ignored links)."""
        self._acm.discard(self._acm_key(a, b))
        self._dirty = True

    def is_allowed(self, a: str, b: str) -> bool:
        """Whether the ACM exempts the pair (a held body and its own gripper are exempt regardless)."""
        return self._acm_key(a, b) in self._acm

    # --- held bodies --------------------------------------------------------------------------
    @property
    def attached(self) -> dict[str, tuple[str, np.ndarray]]:
        """Arm side -> (held body, T_eef_body)."""
        return {side: (name, T.copy()) for side, (name, T, _) in self._held.items()}

    def attach(self, side: str, body_name: str, T_eef_body: np.ndarray) -> None:
        """Make ``body_name`` move rigidly with ``spec.arms[side].eef_frame`` at ``T_eef_body`` (4x4).

        It is then checked against the scene and against every robot link except that gripper's palm
        and fingers (and pairs the ACM allows)."""
        if side not in self.spec.arms:
            raise UnknownNameError("arm side", side, self.spec.arms)
        self._require_body(body_name)
        if side in self._held or any(held[0] == body_name for held in self._held.values()):
            raise ValueError(f"cannot attach '{body_name}' to the {side} gripper: one of them already holds")
        joint, T_joint_eef = self._eef[side]
        T_joint_body = T_joint_eef @ _pose(T_eef_body, "T_eef_body")
        prims = [_prim(body_name, s.kind, s.size, 0.0, T_joint_body @ s.T_body_shape, joint, side)
                 for s in self._bodies[body_name].shapes if s.collide]
        self._held[side] = (body_name, np.array(T_eef_body, float), prims)
        self._dirty = True

    def detach(self, side: str, q: np.ndarray | None = None) -> np.ndarray:
        """Put what ``side`` holds back in the scene at its pose at ``q`` (default: the configuration of
        the last query) and return that T_world_body."""
        if side not in self._held:
            raise ValueError(f"the {side} gripper holds nothing (holding: {sorted(self._held) or 'none'})")
        S = self._last_S if q is None else self._regressor(q)
        if S is None:
            raise ValueError("detach needs the configuration q at which the body is released")
        name, T_eef_body, _ = self._held.pop(side)
        joint, T_joint_eef = self._eef[side]
        F = S.reshape(3, -1, 4)[:, joint - 1] * self._mass
        T_world_joint = np.eye(4)
        T_world_joint[:3, :3], T_world_joint[:3, 3] = F[:, 1:], F[:, 0]
        T_world_body = T_world_joint @ T_joint_eef @ T_eef_body
        self._place_body(name, T_world_body)
        return T_world_body

    # --- queries ------------------------------------------------------------------------------
    @_timed_query
    def in_collision(self, q: np.ndarray) -> bool:
        """True if the robot (or a held body) collides with itself or with the scene at ``q``."""
        at = _AtQ(self, self._regressor(q))
        X = at.S @ self._K
        if any(self._self_hit(p, at) for p in self._self_candidates(X)):
            return True
        return any(self._collide(at.obj(i), self._static[k].obj) for i, k in self._scene_candidates(X))

    @_timed_query
    def check(self, q: np.ndarray) -> CollisionReport:
        """Every colliding pair at ``q``, split into self / scene / held-body collisions."""
        at = _AtQ(self, self._regressor(q))
        X = at.S @ self._K
        self_pairs, scene_pairs, held_pairs = set(), set(), set()
        for p in self._self_candidates(X):
            if self._self_hit(p, at):
                pair = (self._moving[self._pa[p]], self._moving[self._pb[p]])
                a, b = sorted(pair, key=lambda m: (m.held_by is None, m.owner))
                (self_pairs if a.held_by is None else held_pairs).add((a.owner, b.owner))
        for i, k in self._scene_candidates(X):
            if self._collide(at.obj(i), self._static[k].obj):
                m = self._moving[i]
                (held_pairs if m.held_by else scene_pairs).add((m.owner, self._static[k].owner))
        return CollisionReport(tuple(sorted(self_pairs)), tuple(sorted(scene_pairs)), tuple(sorted(held_pairs)))

    @_timed_query
    def clearance(self, q: np.ndarray) -> float:
        """Minimum signed distance (m) from the robot and held bodies to the (padded) scene.

        Negative when in contact: then minus the deepest penetration depth. ``inf`` with no scene."""
        at = _AtQ(self, self._regressor(q))
        C = (at.S @ self._C).T[:, None]
        gap = np.maximum(np.maximum(self._s_lo - C, C - self._s_hi), 0.0)
        bound = np.where(self._mask, np.linalg.norm(gap, axis=2) - self._rb[:, None], np.inf)
        n = max(bound.shape[1], 1)
        return _min_distance(bound.ravel(), lambda p: fcl.distance(
            at.obj(p // n), self._static[p % n].obj, self._dreq, fcl.DistanceResult()))

    @_timed_query
    def self_clearance(self, q: np.ndarray) -> float:
        """Minimum signed distance (m) over the checked self pairs (held bodies included); negative when
        in contact (minus the deepest penetration depth)."""
        at = _AtQ(self, self._regressor(q))
        bound = np.linalg.norm(self._pair_offsets((at.S @ self._C).T), axis=1) - self._R
        return _min_distance(bound, lambda p: self._self_hit(p, at, distance=True))

    @_timed_query
    def base_footprint_in_collision(self, x: float, y: float, yaw: float) -> bool:
        """True if the base link's geometry alone, at planar pose (x m, y m, yaw rad), hits the scene."""
        q = np.zeros(len(self.spec.joint_names))
        q[self.spec.group_indices("base")] = (x, y, yaw)
        at, rows = _AtQ(self, self._regressor(q, remember=False)), self._base_rows
        return any(self._collide(at.obj(i), self._static[k].obj)
                   for i, k in self._scene_candidates(at.S @ self._K_base, rows))

    # --- internals ----------------------------------------------------------------------------
    def _require_body(self, name: str) -> None:
        if name not in self._bodies:
            raise UnknownNameError("body", name, self._bodies)

    def _acm_key(self, a: str, b: str) -> frozenset[str]:
        for n in (a, b):
            if n not in self.spec.links and n not in self._bodies:
                raise UnknownNameError("link or body", n, sorted(self.spec.links) + sorted(self._bodies))
        return frozenset((a, b))

    def _place_body(self, name: str, T_world_body: np.ndarray) -> None:
        body = self._bodies[name] = self._bodies[name].with_pose(_pose(T_world_body, f"pose of '{name}'"))
        for p in self._shapes[name]:
            T = body.T_world_body @ p.T_local
            p.obj.setRotation(T[:3, :3])
            p.obj.setTranslation(T[:3, 3])
            e = np.abs(T[:3, :3]) @ p.half + p.radius
            p.lo, p.hi = T[:3, 3] - e, T[:3, 3] + e
        self._dirty = True

    def _skip(self, a: _Prim, b: _Prim) -> bool:
        if a.owner == b.owner or frozenset((a.owner, b.owner)) in self._acm:
            return True
        if (a.held_by is None) != (b.held_by is None):
            held, link = (a, b) if a.held_by else (b, a)
            return link.owner in self._grasping[held.held_by]  # type: ignore[index]
        return False

    def _refresh(self) -> None:
        """Rebuild the arrays the queries read, after the scene, the ACM or a grasp changed."""
        self._moving = self._robot + [p for _, _, prims in self._held.values() for p in prims]
        held = {name for name, _, _ in self._held.values()}
        floor = {name for name, b in self._bodies.items() if b.category == "structure"}
        self._static = [p for name, prims in self._shapes.items() if name not in held for p in prims
                        if not (name in floor and p.hi[2] - self.padding_m <= FLOOR_TOP_Z_M)]
        M, n_robot = len(self._moving), len(self._robot)
        self._J = np.array([p.joint - 1 for p in self._moving])
        self._Q = np.zeros((M, 4, 4))  # [t | R] of a joint @ Q[m] = [R | t] of primitive m
        self._Q[:, 0, 3] = 1.0
        self._Q[:, 1:] = [p.T_local[:3] for p in self._moving]
        self._Q *= self._mass
        self._C = np.zeros((4 * (self._model.njoints - 1), M))  # S @ C = primitive centres, (3, M)
        for m, p in enumerate(self._moving):
            self._C[4 * p.joint - 4: 4 * p.joint, m] = self._Q[m, :, 3]
        self._rb = np.array([p.bound for p in self._moving])
        pairs = [(i, j) for i, j in combinations(range(M), 2) if not self._skip(self._moving[i], self._moving[j])]
        self._pa, self._pb = (np.array([v[k] for v in pairs], np.intp) for k in (0, 1))
        self._R = self._rb[self._pa] + self._rb[self._pb]
        self._R2 = self._R**2
        self._gmodel.removeAllCollisionPairs()
        self._coal_pair = []  # per checked self pair: its index among coal's collision pairs, or -1
        for i, j in pairs:
            robot = i < n_robot and j < n_robot
            self._coal_pair.append(len(self._gmodel.collisionPairs) if robot else -1)
            if robot:
                self._gmodel.addCollisionPair(pin.CollisionPair(i, j))
        self._gdata = pin.GeometryData(self._gmodel)
        for request in self._gdata.collisionRequests:
            request.enable_contact = False
        self._s_lo = np.array([p.lo for p in self._static]).reshape(-1, 3)
        self._s_hi = np.array([p.hi for p in self._static]).reshape(-1, 3)
        self._mask = np.array([[frozenset((m.owner, s.owner)) not in self._acm for s in self._static]
                               for m in self._moving], dtype=bool).reshape(M, len(self._static))
        self._base_rows = np.array([i for i, p in enumerate(self._moving) if p.owner == self.spec.base_link], int)
        self._build_grid()
        self._K = np.hstack((self._C, self._C * self._g_inv))  # S @ K = [centres | centres / grid cell]
        self._K_base = self._K[:, np.concatenate((self._base_rows, M + self._base_rows))]
        self._dirty = False

    def _build_grid(self) -> None:
        """Voxel grid over the scene: ``_near[c]`` is a lower bound (m) on the distance from any point of
        cell c to the static shapes' AABBs, exact up to the largest bounding radius of a moving
        primitive (``reach``) and inf beyond."""
        n_static, reach = len(self._static), float(self._rb.max())
        lo = self._s_lo.min(0) - reach - GRID_CELL_M if n_static else np.zeros(3)
        hi = self._s_hi.max(0) + reach + GRID_CELL_M if n_static else np.zeros(3)
        cell = max(GRID_CELL_M, float(np.prod(hi - lo) / GRID_MAX_CELLS) ** (1 / 3))
        dims = np.ceil((hi - lo) / cell).astype(int) + 1
        near = np.full(dims, np.inf, dtype=np.float32)
        first = np.floor((self._s_lo - reach - lo) / cell).astype(int)
        last = np.floor((self._s_hi + reach - lo) / cell).astype(int) + 1
        for k in range(n_static):
            gaps = []  # per axis, squared gaps between the cells' slabs and the shape's AABB
            for d in range(3):
                edge = lo[d] + np.arange(first[k, d], last[k, d]) * cell
                gaps.append(np.maximum(np.maximum(self._s_lo[k, d] - edge - cell, edge - self._s_hi[k, d]), 0.0) ** 2)
            dist = np.sqrt(gaps[0][:, None, None] + gaps[1][None, :, None] + gaps[2][None, None, :]) - 1e-6
            region = tuple(slice(a, b) for a, b in zip(first[k], last[k]))
            near[region] = np.minimum(near[region], dist)
        self._g_inv, self._g_off = 1.0 / cell, (lo / cell)[:, None]
        self._g_strides = np.array([dims[1] * dims[2], dims[2], 1], dtype=np.intp)
        self._near = near.ravel()

    def _regressor(self, q: np.ndarray, remember: bool = True) -> np.ndarray:
        """Joint frames at ``q`` as a (3, 4n) matrix of blocks [t | R] / total mass, pinocchio joint order."""
        if self._dirty:
            self._refresh()
        q = np.asarray(q, dtype=float)
        if q.shape != self._src.shape:
            raise ValueError(f"q must have shape {self._src.shape} in spec.joint_names order, got {q.shape}")
        if not self._identity:
            q, q_spec = np.zeros(self._model.nq), q
            q[self._dst] = q_spec[self._src]
        S = pin.computeStaticRegressor(self._model, self._data, q)
        if remember:
            self._last_S = S
        return S

    def _self_candidates(self, X: np.ndarray) -> Iterator[int]:
        """Indices of the checked self pairs whose bounding spheres overlap (``X = S @ K``)."""
        D = self._pair_offsets(X[:, : len(self._moving)].T)
        return iter((np.einsum("ij,ij->i", D, D) <= self._R2).nonzero()[0].tolist())

    def _pair_offsets(self, centres: np.ndarray) -> np.ndarray:
        """(P, 3) centre differences of the checked self pairs from the (M, 3) primitive centres. (A
        gather, not a matmul with a +-1 pair matrix: with two held plates of 25 shapes there are
        2,400 pairs and the (M, P) matrix costs 3x the gather.)"""
        return centres[self._pa] - centres[self._pb]

    def _scene_candidates(self, X: np.ndarray, rows: np.ndarray | None = None) -> Iterator[tuple[int, int]]:
        """(moving, static) pairs not allowed by the ACM whose bounding sphere and AABB overlap, for the
        moving primitives ``rows`` (default all); ``X`` = [centres | centres / cell], (3, 2 len(rows)).

        Centres outside the grid land on arbitrary cells; they are farther than any bounding radius
        from every scene shape, so the exact sphere test below rejects them."""
        n = X.shape[1] // 2
        lin = self._g_strides @ (X[:, n:] - self._g_off).astype(np.intp)
        rb = self._rb if rows is None else self._rb[rows]
        close = np.take(self._near, lin, mode="clip") <= rb
        if not close.any():
            return
        r = close.nonzero()[0]
        m = r if rows is None else rows[r]
        C = X[:, r].T[:, None]
        gap = np.maximum(np.maximum(self._s_lo - C, C - self._s_hi), 0.0)
        hit = (np.einsum("rkd,rkd->rk", gap, gap) <= (rb[r] ** 2)[:, None]) & self._mask[m]
        i, k = hit.nonzero()
        yield from zip(m[i].tolist(), k.tolist())

    def _self_hit(self, p: int, at: _AtQ, distance: bool = False) -> float:
        """Whether checked self pair ``p`` collides (with ``distance``: its signed distance, m)."""
        cp = self._coal_pair[p]
        if cp >= 0:
            at.coal()
            if distance:
                return pin.computeDistance(self._gmodel, self._gdata, cp).min_distance
            return pin.computeCollision(self._gmodel, self._gdata, cp)
        a, b = at.obj(self._pa[p]), at.obj(self._pb[p])
        return fcl.distance(a, b, self._dreq, fcl.DistanceResult()) if distance else self._collide(a, b)

    def _collide(self, a: fcl.CollisionObject, b: fcl.CollisionObject) -> bool:
        if fcl.collide(a, b, self._req, self._res):
            self._res.contacts.clear()
            self._res.is_collision = False
            return True
        return False

    def _check_regressor(self) -> None:
        """The fast path relies on pinocchio's static regressor holding every oMi / total mass."""
        q = pin.randomConfiguration(self._model, -np.ones(self._model.nq), np.ones(self._model.nq))
        S = pin.computeStaticRegressor(self._model, self._data, q).reshape(3, -1, 4) * self._mass
        pin.forwardKinematics(self._model, self._data, q)
        for j in range(1, self._model.njoints):
            M = self._data.oMi[j]
            if not (np.allclose(S[:, j - 1, 0], M.translation) and np.allclose(S[:, j - 1, 1:], M.rotation)):
                raise RuntimeError("pinocchio's static regressor no longer returns the joint frames")


def check_keyframes(spec: RobotSpec) -> None:
    """No keyframe of ``spec`` (grippers open, base at the origin) has the robot collide with itself:
    the search starts, retracts and carries in them, so one that does fails every plan. A
    :class:`~momagen.errors.SpecError` naming ``robot.yaml``, the keyframe and the link pairs."""
    world = CollisionWorld(spec)
    for name in spec.keyframes:
        pairs = world.check(spec.keyframe_q(name)).self_pairs
        if pairs:
            raise SpecError(spec.spec_path, f"keyframes.{name}",
                            "the robot collides with itself there (" + ", ".join(f"{a} with {b}" for a, b in pairs)
                            + "): change the keyframe, or list a pair that may touch in collision_ignore")
