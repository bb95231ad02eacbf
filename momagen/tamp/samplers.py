"""Samplers of the navigation search: base pose -> torso (eyes) -> arm IK, and the paper's gate.

Each sampler is a generator that takes an explicit ``numpy.random.Generator`` and yields
candidates or :class:`Rejection` records (stage, reason, values) for the search utility to count
and log; none knows about the search tree or about logging. Whatever moves the simulator to test
a candidate does so inside ``backend.state_saver()``.

Failure classes for the generator's statistics: ``base_sampling`` when
:func:`base_pose_candidates` yields no :class:`BaseCandidate` (every rejection has a stage
``base_footprint``, ``base_reach`` or ``base_visibility``); ``base_ik`` when candidates survive
but :func:`arm_ik_candidates` yields no solution for any of them (stages ``arm_ik``,
``arm_collision``, ``contact_ik``, ``contact_collision``).

Base sampling improves on the paper's uniform ring (distance uniform in [0, 1.5] m, yaw so the
target lies in the arm workspace): the distance is drawn from a band of the farthest horizontal
reach the torso and arm allow at the target's height (:func:`reach_band_m`), and the target's
bearing inside the workspace heading range leans towards the acting arm (:func:`_bearing`). On
pick_cup, 51 of 200 such draws end in a collision-free arm IK solution against 28 of 200 ring
draws (``tests/test_samplers.py``). Candidates are filtered by cheap tests (footprint collision,
analytic reach over a grid of torso poses, :class:`ReachModel`) and ranked by reach margin,
distance travelled and a ray-cast visibility estimate, so that IK only runs for the best few.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from momagen.planning.collision import CollisionWorld
from momagen.planning.kinematics import IKOptions, IKResult, Kinematics
from momagen.sim_backends.base import SimBackend
from momagen.tamp.visibility import make_visibility_fn, object_surface_points, visibility_at
from momagen.world.geometry import T_from_xyyaw, wrap_angle
from momagen.world.robot import RobotSpec

REACH_BAND = (0.4, 0.75)  # base-to-target distances drawn in this share of the farthest horizontal reach
TORSO_GRID = 5  # values per torso pitch joint in the reach model's torso grid
TORSO_YAWS_RAD = (-0.5, 0.0, 0.5)  # torso yaw values of the reach model
MIN_SHOULDER_Z_M = 0.5  # torso configurations that put a shoulder lower are left out of the reach model
DISTINCT_RAD = 0.05  # two solutions closer than this in every joint are the same solution

SideTarget = tuple[str, np.ndarray]  # (arm side, T_world_eef)


@dataclass(frozen=True)
class BaseCandidate:
    """A base pose (x, y in m, yaw in rad) that passed the cheap tests, with its ranking terms.

    ``reach_margin_m``: the smallest arm reach margin over the targets with the best torso of the
    reach model (> 0 is within reach); ``visible_fraction``: ray-cast estimate from the eyes turned
    towards the look point (NaN without a backend); ``torso_q``: that best torso, an IK seed hint.
    """

    x: float
    y: float
    yaw: float
    score: float
    reach_margin_m: float
    visible_fraction: float
    torso_q: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    @property
    def T_world_base(self) -> np.ndarray:
        return T_from_xyyaw(self.x, self.y, self.yaw)

    def q(self, q_ref: np.ndarray, spec: RobotSpec) -> np.ndarray:
        """``q_ref`` with its base replaced by this pose."""
        q = np.array(q_ref, float)
        q[spec.group_indices("base")] = (self.x, self.y, self.yaw)
        return q


@dataclass(frozen=True)
class Rejection:
    """Why a candidate was dropped: the sampler stage, a one-line reason and the numbers behind it."""

    stage: str
    reason: str
    values: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ScoreWeights:
    """Weights of the base-candidate score (higher is better)."""

    reach: float = 1.0
    """Per unit of reach margin, saturating at ``reach_cap_m``."""
    reach_cap_m: float = 0.15
    """Margins beyond this many m score no better."""
    travel_per_m: float = 0.3
    """Cost per m of straight-line distance from the current base."""
    visibility: float = 1.0
    """Per unit of the ray-cast visible fraction."""


# ---------------------------------------------------------------------------------------------- reach model
def _shoulder_link(spec: RobotSpec, side: str) -> str:
    return spec.joints[spec.arms[side].joints[0]].child  # its frame origin is the first arm joint's


def reach_torso_configs(spec: RobotSpec) -> np.ndarray:
    """(K, 4) torso configurations the analytic reach test considers: the keyframes, then a grid.

    The grid spans the pitch joints' limits (:data:`TORSO_GRID` values each) and a few torso yaws
    (:data:`TORSO_YAWS_RAD`), joints beyond the first three pitch joints held at 0.
    """
    names = spec.joint_groups["torso"]
    lo, hi = spec.limits(names)
    keyframes = [spec.keyframe_q(k)[spec.group_indices("torso")] for k in ("untucked", "canonical")]
    axes = [np.linspace(lo[j], hi[j], TORSO_GRID) for j in range(min(3, len(names)))]
    if len(names) > 3:
        axes.append(np.clip(np.array(TORSO_YAWS_RAD), lo[3], hi[3]))
    grid = [np.array(v + (0.0,) * (len(names) - len(v))) for v in itertools.product(*[a.tolist() for a in axes])]
    return np.array(keyframes + grid)


def shoulder_positions(kin: Kinematics, torso_qs: np.ndarray) -> dict[str, np.ndarray]:
    """Side -> (K, 3) shoulder (first arm joint) positions in the base frame for each torso configuration."""
    spec = kin.spec
    links = {side: _shoulder_link(spec, side) for side in spec.arms}
    out = {side: np.zeros((len(torso_qs), 3)) for side in spec.arms}
    q = spec.keyframe_q("untucked")
    for k, torso in enumerate(np.asarray(torso_qs, float)):
        q[spec.group_indices("torso")] = torso
        poses = kin.fk_many(q, list(links.values()))
        for side, link in links.items():
            out[side][k] = poses[link][:3, 3]
    return out


@dataclass(frozen=True)
class ReachModel:
    """Shoulder positions over a set of torso configurations, for vectorised reach margins.

    The margin of a target from a base pose is ``reach - |p_base_target - p_base_shoulder|``
    (:meth:`Kinematics.reach_margin` with that torso), maximised over the torso set, with one
    torso shared by every target.
    """

    torso_qs: np.ndarray  # (K, n_torso)
    shoulders: dict[str, np.ndarray]  # side -> (K, 3), base frame
    reach_m: dict[str, float]

    @classmethod
    def build(cls, kin: Kinematics, torso_qs: np.ndarray | None = None) -> ReachModel:
        torso_qs = reach_torso_configs(kin.spec) if torso_qs is None else np.asarray(torso_qs, float)
        shoulders = shoulder_positions(kin, torso_qs)
        keep = np.all([s[:, 2] >= MIN_SHOULDER_Z_M for s in shoulders.values()], axis=0)
        keep[:2] = True  # the keyframes stay whatever their height
        return cls(torso_qs[keep], {side: s[keep] for side, s in shoulders.items()}, kin.arm_reach_m)

    def margins(self, sides: Sequence[str], p_base_targets: np.ndarray) -> np.ndarray:
        """(K,) smallest margin over the targets (T, 3, base frame) for each torso configuration."""
        dist = np.stack([np.linalg.norm(self.shoulders[s] - p, axis=1) for s, p in zip(sides, p_base_targets)], axis=1)
        reach = np.array([self.reach_m[s] for s in sides])
        return (reach[None, :] - dist).min(axis=1)


# ---------------------------------------------------------------------------------------------- base poses
def reach_band_m(reach: ReachModel, sides: Sequence[str], target_z_m: float,
                 radius_range: tuple[float, float]) -> tuple[float, float]:
    """Distances (m) from the base origin to a target at height ``target_z_m`` to draw from.

    The arm's horizontal reach at that height from the farthest-forward shoulder the torso can
    take (of the reach model's torsos with every acting shoulder above the target) is
    ``R = x_shoulder + sqrt(reach^2 - dz^2)``; the band is :data:`REACH_BAND` x R, intersected
    with ``radius_range`` (all of ``radius_range`` if they do not meet).
    """
    sides = list(dict.fromkeys(sides))
    above = np.all([reach.shoulders[s][:, 2] >= target_z_m for s in sides], axis=0)
    rows = np.flatnonzero(above) if above.any() else np.arange(len(reach.torso_qs))
    horizontal = np.min([reach.shoulders[s][rows, 0] + np.sqrt(np.maximum(
        0.0, reach.reach_m[s] ** 2 - (target_z_m - reach.shoulders[s][rows, 2]) ** 2)) for s in sides], axis=0)
    far = float(horizontal.max())
    lo, hi = max(radius_range[0], REACH_BAND[0] * far), min(radius_range[1], REACH_BAND[1] * far)
    return (lo, hi) if lo < hi else (float(radius_range[0]), float(radius_range[1]))


def _bearing(rng: np.random.Generator, sides: Sequence[str], heading: tuple[float, float]) -> float:
    """Bearing (rad) of the target in the base frame within ``heading``: its density rises linearly
    towards the acting arm's side (left: +, right: -); uniform when both arms act."""
    lo, hi = heading
    acting = set(sides)
    if acting == {"left"}:
        return lo + (hi - lo) * math.sqrt(rng.uniform())
    if acting == {"right"}:
        return hi - (hi - lo) * math.sqrt(rng.uniform())
    return float(rng.uniform(lo, hi))


def base_pose_candidates(spec: RobotSpec, kin: Kinematics, world: CollisionWorld, targets: Sequence[SideTarget],
                         look_point_world: np.ndarray, rng: np.random.Generator, n: int = 200,
                         radius_range: tuple[float, float] = (0.3, 1.2), *, q_current: np.ndarray | None = None,
                         backend: SimBackend | None = None, object_name: str | None = None,
                         batch_size: int | None = None, min_reach_margin_m: float = 0.0,
                         min_visible_fraction: float = 0.0, n_points: int = 48,
                         weights: ScoreWeights | None = None,
                         reach: ReachModel | None = None) -> Iterator[BaseCandidate | Rejection]:
    """Base poses from which the targets ``[(side, T_world_eef), ...]`` may be reached, best first.

    ``n`` samples in batches of ``batch_size`` (default: one batch). Each puts the targets'
    centroid at a bearing within ``spec.arm_workspace_heading_rad`` skewed towards the acting
    arm's side (:func:`_bearing`), at a distance drawn uniformly from :func:`reach_band_m`, seen
    from a direction drawn uniformly around it (the paper draws the distance uniformly in
    [0, 1.5] m). Rejected in order, with a :class:`Rejection` yielded for each:
    ``base_footprint`` (the base link hits the scene), ``base_reach`` (some target beyond
    ``min_reach_margin_m`` for every torso of the reach model), ``base_visibility`` (with a
    backend and ``object_name``: ray-cast visible fraction of the object from the eyes camera at
    the 'untucked' torso, turned towards ``look_point_world``, below ``min_visible_fraction``; the
    robot is placed there inside one state saver per batch). The survivors of a batch are yielded
    sorted by :class:`ScoreWeights` score (ties by draw order). Pass ``reach`` to reuse a
    :class:`ReachModel` (building one takes ~5 ms).
    """
    weights = weights or ScoreWeights()
    reach = reach or ReachModel.build(kin)
    if not targets:
        raise ValueError("base_pose_candidates needs at least one (side, T_world_eef) target")
    sides = [s for s, _ in targets]
    p_world = np.array([np.asarray(T, float)[:3, 3] for _, T in targets])
    anchor = p_world.mean(axis=0)
    band = reach_band_m(reach, sides, float(anchor[2]), radius_range)
    ref = spec.keyframe_q("untucked") if q_current is None else np.array(q_current, float)
    base_idx = spec.group_indices("base")
    current_xy = None if q_current is None else np.asarray(q_current, float)[base_idx[:2]]
    look = object_name is not None and backend is not None
    points = object_surface_points(backend.scene.body(object_name), n_points, rng) if look else None  # type: ignore[union-attr]
    q_eyes = spec.keyframe_q("untucked")
    q_eyes[spec.group_indices("left_arm")] = ref[spec.group_indices("left_arm")]
    q_eyes[spec.group_indices("right_arm")] = ref[spec.group_indices("right_arm")]
    batch_size = batch_size or n
    for start in range(0, n, batch_size):
        survivors: list[tuple[float, float, float, float, int]] = []  # x, y, yaw, margin, torso index
        for _ in range(start, min(n, start + batch_size)):
            phi = _bearing(rng, sides, spec.arm_workspace_heading_rad)
            d = float(rng.uniform(*band))
            psi = float(rng.uniform(-math.pi, math.pi))  # world direction from the base to the anchor
            x, y = anchor[0] - d * math.cos(psi), anchor[1] - d * math.sin(psi)
            yaw = float(wrap_angle(psi - phi))
            values = {"x": x, "y": y, "yaw": yaw, "distance_m": d, "bearing_rad": phi}
            if world.base_footprint_in_collision(x, y, yaw):
                yield Rejection("base_footprint", "the base footprint collides with the scene", values)
                continue
            c, s_ = math.cos(yaw), math.sin(yaw)
            rel = p_world - np.array([x, y, 0.0])
            p_base = np.column_stack([c * rel[:, 0] + s_ * rel[:, 1], -s_ * rel[:, 0] + c * rel[:, 1], rel[:, 2]])
            margins = reach.margins(sides, p_base)
            best = int(np.argmax(margins))
            if margins[best] < min_reach_margin_m:
                yield Rejection("base_reach", f"a target is out of reach for every torso of the reach model: margin "
                                f"{margins[best]:.3f} m < {min_reach_margin_m:.3f} m", {**values, "margin_m": float(margins[best])})
                continue
            survivors.append((x, y, yaw, float(margins[best]), best))
        if not survivors:
            continue
        vis = np.full(len(survivors), math.nan)
        if look:
            qs = np.array([q_eyes.copy() for _ in survivors])
            qs[:, base_idx] = [(x, y, yaw) for x, y, yaw, _, _ in survivors]
            vis = visibility_at(backend, spec, qs, object_name, points, aim_at_world=np.asarray(look_point_world, float))  # type: ignore[arg-type]
        ranked = []
        for i, (x, y, yaw, margin, best) in enumerate(survivors):
            values = {"x": x, "y": y, "yaw": yaw, "margin_m": margin}
            if look and vis[i] < min_visible_fraction:
                yield Rejection("base_visibility", f"the target is hidden from the eyes: visible fraction {vis[i]:.2f} "
                                f"< {min_visible_fraction:.2f}", {**values, "visible_fraction": float(vis[i])})
                continue
            score = weights.reach * min(margin, weights.reach_cap_m) / weights.reach_cap_m
            if current_xy is not None:
                score -= weights.travel_per_m * math.hypot(x - current_xy[0], y - current_xy[1])
            if look:
                score += weights.visibility * float(vis[i])
            ranked.append(BaseCandidate(x, y, yaw, score, margin, float(vis[i]), reach.torso_qs[best].copy()))
        yield from sorted(ranked, key=lambda cand: -cand.score)


# ---------------------------------------------------------------------------------------------- torso
def _distinct(q: np.ndarray, found: list[np.ndarray], idx: np.ndarray, tol: float = DISTINCT_RAD) -> bool:
    return all(np.max(np.abs(q[idx] - f[idx])) > tol for f in found)


def torso_candidates(kin: Kinematics, q_base: np.ndarray, look_point: np.ndarray, rng: np.random.Generator, n: int,
                     *, hold: dict[str, np.ndarray] | None = None,
                     visibility_fn: Callable[[np.ndarray], float] | None = None, min_visible_fraction: float = 0.5,
                     options: IKOptions | None = None) -> Iterator[np.ndarray | Rejection]:
    """Full configurations that aim the eyes at ``look_point`` (world, m), from ``n`` look-at solves.

    ``q_base`` gives the base (and the arms); seeds are the 'untucked' and 'canonical' torsos, then
    random perturbations (0.3 rad) of them. ``hold`` keeps arm eef poses (see
    :meth:`Kinematics.solve_look_at`). Only solutions distinct from those already yielded (by more
    than :data:`DISTINCT_RAD` in some torso joint) are yielded; repeats are skipped silently.
    With ``visibility_fn`` (``q -> fraction``, e.g. :func:`~momagen.tamp.visibility.make_visibility_fn`)
    a solution below ``min_visible_fraction`` is a ``torso_visibility`` rejection (hard visibility).
    """
    spec = kin.spec
    idx = spec.group_indices("torso")
    lo, hi = spec.limits(spec.joint_groups["torso"])
    keyframes = [spec.keyframe_q(k)[idx] for k in ("untucked", "canonical")]
    options = options or IKOptions(max_restarts=2)
    found: list[np.ndarray] = []
    for i in range(n):
        torso = keyframes[i % 2] if i < 2 else np.clip(keyframes[i % 2] + rng.normal(0.0, 0.3, len(idx)), lo, hi)
        seed = np.array(q_base, float)
        seed[idx] = torso
        result = kin.solve_look_at(look_point, seed, rng, hold=hold, options=options)
        if not result.success:
            yield Rejection("torso_look_at", f"look-at solve failed: {result.reason}",
                            {"attempt": i, "rot_err_rad": result.rot_err_rad, "pos_err_m": result.pos_err_m})
            continue
        if not _distinct(result.q, found, idx):
            continue
        found.append(result.q)
        if visibility_fn is not None:
            fraction = visibility_fn(result.q)
            if fraction < min_visible_fraction:
                yield Rejection("torso_visibility", f"target occluded or out of the frustum: visible fraction "
                                f"{fraction:.2f} < {min_visible_fraction:.2f}", {"attempt": i, "visible_fraction": fraction})
                continue
        yield result.q


# ---------------------------------------------------------------------------------------------- arm IK
def _spread(n: int, k: int) -> list[int]:
    """Indices of up to ``k`` of ``n`` items spread evenly, the last one included."""
    m = min(n, max(k, 0))
    return [math.ceil((j + 1) * n / m) - 1 for j in range(m)]


def _at_share(items: Sequence[np.ndarray], k: int, n: int) -> np.ndarray:
    """The item of ``items`` at the same share of its length as index ``k`` of ``n``."""
    return items[math.ceil((k + 1) * len(items) / n) - 1]


def _solve(kin: Kinematics, sides: list[str], poses: dict[str, np.ndarray], seed: np.ndarray, rng: np.random.Generator,
           with_torso: bool, options: IKOptions) -> tuple[IKResult, str]:
    """One IK solve for the acting arms; returns the result and the side that failed ('' if none)."""
    if len(sides) == 2 and with_torso:
        result = kin.solve_bimanual(poses["left"], poses["right"], seed, rng, options)
        return result, "" if result.success else "left and right"
    q, result = seed, None
    for side in sides:
        solve = kin.solve_arm_torso if with_torso else kin.solve_arm
        result = solve(side, poses[side], q, rng, options)
        if not result.success:
            return result, side
        q = result.q
    return result, ""  # type: ignore[return-value]


def _pregrasp(kin: Kinematics, world: CollisionWorld, poses: dict[str, np.ndarray], seed: np.ndarray,
              rng: np.random.Generator, with_torso: bool, options: IKOptions, i: int) -> np.ndarray | Rejection:
    """The pregrasp solve of one seed (number ``i``) for the eef poses ``poses``, collision-checked."""
    result, failed = _solve(kin, [s for s in kin.spec.arms if s in poses], poses, seed, rng, with_torso, options)
    if failed:
        return Rejection("arm_ik", f"pregrasp of the {failed} arm: {result.reason}",
                         {"seed": i, "pos_err_m": result.pos_err_m, "rot_err_rad": result.rot_err_rad, "q": result.q})
    report = world.check(result.q)
    if report.in_collision:
        pairs = report.self_pairs + report.scene_pairs + report.attached_pairs
        return Rejection("arm_collision", f"pregrasp configuration collides: {pair_list(pairs)}",
                         {"seed": i, "pairs": pairs, "q": result.q})
    return result.q


def pair_list(pairs: Sequence[tuple[str, str]]) -> str:
    """Every colliding pair, ``a × b`` comma separated (the log names all of them, not a few)."""
    return ", ".join(f"{a} × {b}" for a, b in pairs)


def _contact_pairs(world: CollisionWorld, sides: list[str], target_object: str) -> set[frozenset[str]]:
    """Pairs that may touch at contact poses: the acting grippers' palm and fingers, and what they hold,
    against the target object."""
    spec = world.spec
    names = {n for s in sides for n in (spec.arms[s].palm_link, *spec.arms[s].finger_links)}
    names |= {world.attached[s][0] for s in sides if s in world.attached}
    return {frozenset((n, target_object)) for n in names}


def arm_ik_candidates(kin: Kinematics, world: CollisionWorld, q: np.ndarray, side_targets: dict[str, list[np.ndarray]],
                      rng: np.random.Generator, with_torso: bool, n_seeds: int, *, target_object: str | None = None,
                      max_contacts: int = 3, options: IKOptions | None = None,
                      hold: dict[str, np.ndarray] | None = None) -> Iterator[np.ndarray | Rejection]:
    """Full configurations at the pregrasp for which every subsampled contact pose is reachable too.

    ``side_targets[side]`` is that arm's pregrasp ``T_world_eef`` first, then its contact poses; up
    to ``max_contacts`` of those are kept, evenly spread, the last included (the two arms' lists
    are paired by their position along the list). Per seed (``q`` itself, then 'untucked' arms,
    then random perturbations of them, the torso too when ``with_torso``): the pregrasp by
    :meth:`Kinematics.solve_bimanual` (both arms with the torso), :meth:`~Kinematics.solve_arm_torso`
    (one) or arm-only solves; then the contact poses by arm-only solves chained from the pregrasp
    (the torso holds still during contact replay), without restarts so that the chain stays on
    one IK branch. The pregrasp must be collision-free (``world.check``); at contact poses, the
    collision pairs between the acting grippers (palm, fingers, held bodies) and ``target_object``
    are ignored, because contact touches the object on purpose; without ``target_object``
    contact poses are not collision-checked. ``hold`` maps arms that only hold an object in this
    phase to the eef pose ``T_world_eef`` they keep at the pregrasp: with ``with_torso`` they are
    solved with the acting arms, so that a torso turned for the acting arm does not push the held
    object into the furniture; a seed for which that fails (often the elbow meets the bent torso)
    is solved again with those arms left as they are in ``q``. Distinct solutions are yielded;
    every failed seed is a :class:`Rejection` (``arm_ik``, ``arm_collision``, ``contact_ik``,
    ``contact_collision``).
    """
    spec = kin.spec
    sides = [s for s in spec.arms if side_targets.get(s)]
    if not sides:
        raise ValueError(f"side_targets must give at least one pose list for the sides {', '.join(spec.arms)}")
    options = options or IKOptions(max_restarts=2)
    chain = replace(options, max_restarts=0)
    contacts = {s: list(side_targets[s][1:]) for s in sides}
    n_contacts = max(len(c) for c in contacts.values())
    picks = _spread(n_contacts, max_contacts)
    hold = {s: T for s, T in (hold or {}).items() if s not in sides} if with_torso else {}
    acting = {s: side_targets[s][0] for s in sides}
    variants = [acting | hold, acting] if hold else [acting]  # held arms kept first, else left as they are
    moving = np.concatenate([spec.group_indices(f"{s}_arm") for s in sides]
                            + ([spec.group_indices("torso")] if with_torso else []))
    lo, hi = spec.limits(tuple(spec.joint_names[i] for i in moving))
    solved = np.concatenate([moving] + [spec.group_indices(f"{s}_arm") for s in hold])  # what tells solutions apart
    untucked = spec.keyframe_q("untucked")
    allowed = _contact_pairs(world, sides, target_object) if target_object else set()
    found: list[np.ndarray] = []
    for i in range(n_seeds):
        seed = np.array(q, float)
        if i >= 1:
            seed[moving] = untucked[moving] if i == 1 else np.clip(untucked[moving] + rng.normal(0.0, 0.4, len(moving)), lo, hi)
        for targets in variants:
            q_pre = _pregrasp(kin, world, targets, seed, rng, with_torso, options, i)
            if not isinstance(q_pre, Rejection):
                break
        if isinstance(q_pre, Rejection):
            yield q_pre
            continue
        q_k, failure = q_pre, None
        for k in picks:
            poses = {s: _at_share(contacts[s], k, n_contacts) for s in sides if contacts[s]}
            result, failed = _solve(kin, list(poses), poses, q_k, rng, False, chain)
            if failed:
                failure = Rejection("contact_ik", f"contact pose {k} of the {failed} arm: {result.reason}",
                                    {"seed": i, "contact": k, "pos_err_m": result.pos_err_m, "q": result.q})
                break
            q_k = result.q
            if target_object is not None:
                report = world.check(q_k)
                pairs = [p for p in report.self_pairs + report.scene_pairs + report.attached_pairs
                         if frozenset(p) not in allowed]
                if pairs:
                    failure = Rejection("contact_collision", f"contact pose {k} collides: {pair_list(pairs)}",
                                        {"seed": i, "contact": k, "pairs": tuple(pairs), "q": q_k})
                    break
        if failure is not None:
            yield failure
            continue
        if _distinct(q_pre, found, solved, 1e-2):
            found.append(q_pre)
            yield q_pre


# ---------------------------------------------------------------------------------------------- gate
@dataclass(frozen=True)
class GateResult:
    """Outcome of :func:`gate`; unpacks as ``ok, reason``. ``q``: the configuration that passed
    (current base, torso possibly re-aimed, arms at the pregrasp), else None."""

    ok: bool
    reason: str
    q: np.ndarray | None = None
    visible_fraction: float = 0.0

    def __iter__(self) -> Iterator[Any]:
        return iter((self.ok, self.reason))


def gate(kin: Kinematics, world: CollisionWorld, backend: SimBackend, q_current: np.ndarray,
         targets: dict[str, list[np.ndarray]], look_point: np.ndarray, threshold: float, *, object_name: str,
         rng: np.random.Generator, n_seeds: int = 2, max_contacts: int = 3, n_points: int = 64,
         n_torso: int = 4) -> GateResult:
    """The paper's gate: may the robot manipulate from where it stands, without navigating?

    Visible: the ray-cast visible fraction of ``object_name`` from the current eyes pose is at
    least ``threshold``, or becomes so after a look-at adjustment of the torso alone
    (:func:`torso_candidates`, ``n_torso`` solves). Reachable: :func:`arm_ik_candidates` with the
    base and that torso fixed yields a collision-free pregrasp whose (up to ``max_contacts``)
    contact poses are reachable. Visibility is tested first, being cheaper.
    """
    spec = kin.spec
    points = object_surface_points(backend.scene.body(object_name), n_points, rng)
    visibility = make_visibility_fn(backend, spec, object_name, points)
    q = np.array(q_current, float)
    fraction = visibility(q)
    if fraction < threshold:
        adjusted = next((c for c in torso_candidates(kin, q, look_point, rng, n_torso, visibility_fn=visibility,
                                                     min_visible_fraction=threshold)
                         if not isinstance(c, Rejection)), None)
        if adjusted is None:
            return GateResult(False, f"target not visible from the current eyes pose (fraction {fraction:.2f} < "
                                     f"{threshold:.2f}) and no look-at of the torso makes it so", None, fraction)
        q, fraction = adjusted, visibility(adjusted)
    last = "no IK seed tried"
    for item in arm_ik_candidates(kin, world, q, targets, rng, False, n_seeds, target_object=object_name,
                                  max_contacts=max_contacts):
        if isinstance(item, Rejection):
            last = item.reason
            continue
        return GateResult(True, f"pregrasp reachable and target visible (fraction {fraction:.2f}) from the current base",
                          item, fraction)
    return GateResult(False, f"pregrasp not reachable from the current base: {last}", None, fraction)
