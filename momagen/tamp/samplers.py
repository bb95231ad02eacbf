"""Samplers of the navigation search: base pose -> torso (eyes); arm IK and the gate are :mod:`.arm_samplers`.

Each sampler is a generator that takes an explicit ``numpy.random.Generator`` and yields
candidates or :class:`Rejection` records (stage, reason, values) for the search utility to count
and log; none knows about the search tree or about logging. Whatever moves the simulator to test
a candidate does so in a look (``backend.looking()``), which leaves the run untouched.

Failure classes for the generator's statistics: ``base_sampling`` when
:func:`base_pose_candidates` yields no :class:`BaseCandidate` (every rejection has a stage
``base_footprint``, ``base_reach`` or ``base_visibility``); ``base_ik`` when candidates survive
but :func:`~.arm_samplers.arm_ik_candidates` yields no solution for any of them (stages ``arm_ik``,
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
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from momagen.planning.collision import CollisionWorld
from momagen.planning.kinematics import IKOptions, Kinematics
from momagen.sim_backends.base import SimBackend
from momagen.tamp.visibility import object_surface_points, visibility_at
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
    robot is placed there in one look per batch). The survivors of a batch are yielded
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
def distinct_solution(q: np.ndarray, found: list[np.ndarray], idx: np.ndarray, tol: float = DISTINCT_RAD) -> bool:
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
        if not distinct_solution(result.q, found, idx):
            continue
        found.append(result.q)
        if visibility_fn is not None:
            fraction = visibility_fn(result.q)
            if fraction < min_visible_fraction:
                yield Rejection("torso_visibility", f"target occluded or out of the frustum: visible fraction "
                                f"{fraction:.2f} < {min_visible_fraction:.2f}", {"attempt": i, "visible_fraction": fraction})
                continue
        yield result.q
