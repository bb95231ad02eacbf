"""Soft visibility while navigating: the base and the torso keep the eyes on the target along a drive.

:func:`face_target_path` turns the (holonomic) base along its planned path to keep the target at the
bearing it will have on arrival, where that stays collision free; :func:`aim_torso` turns the torso
to aim the eyes at the target before the base moves (towards the side it will come round from when
it is behind), and :func:`gaze_torso_path` re-aims it along the timed path with look-at solves,
within the torso's velocity limits (:func:`track_within_limits`), keeping the plain blend where the
gaze would collide (:func:`clear_gaze_path`); :func:`gaze_angles` is its cost, the angle between the
camera axis and the target. Lengths in m, angles in rad.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from momagen.planning.kinematics import IKOptions, Kinematics
from momagen.planning.motion import interpolate_check, unwrap_yaw
from momagen.world.geometry import wrap_angle


@dataclass(frozen=True)
class GazeConfig:
    """Settings of the soft visibility constraint during navigation (:func:`gaze_torso_path`)."""

    stride: int = 5
    """Solve the look-at every this many waypoints and interpolate in between."""
    smoothing: int = 9
    """Width (waypoints) of the moving average applied to the torso path."""
    velocity_scale: float = 0.8
    """Torso joints move at most this share of their URDF velocity limits."""
    max_bearing_deg: float = 90.0
    """A target further round than this from the base's heading is aimed at through a stand-in point
    at this bearing on the side it will come into view from: a look-at at a point behind the robot
    sits at a saddle (either way round is as good) and does not turn the torso at all."""
    sweep_step_deg: float = 30.0
    """Largest turn of the aim per look-at solve when the eyes must turn far (:func:`aim_torso`)."""

    def __post_init__(self) -> None:
        for name in ("stride", "smoothing"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"GazeConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.velocity_scale <= 1.0:
            raise ValueError(f"GazeConfig.velocity_scale must be in (0, 1], got {self.velocity_scale}")
        if not 0.0 < self.sweep_step_deg <= 180.0:
            raise ValueError(f"GazeConfig.sweep_step_deg must be in (0, 180], got {self.sweep_step_deg}")
        if not 0.0 < self.max_bearing_deg <= 180.0:
            raise ValueError(f"GazeConfig.max_bearing_deg must be in (0, 180], got {self.max_bearing_deg}")



def gaze_angles(kin: Kinematics, q_path: np.ndarray, point_world: np.ndarray) -> np.ndarray:
    """(T,) angle (rad) between the eyes camera's +x axis and the direction to ``point_world``: the soft cost."""
    frame = kin.spec.cameras[kin.spec.head_camera].frame
    out = np.empty(len(q_path))
    for t, q in enumerate(np.asarray(q_path, float)):
        T = kin.fk(q, frame)
        d = np.asarray(point_world, float) - T[:3, 3]
        out[t] = math.acos(max(-1.0, min(1.0, float(T[:3, 0] @ d) / max(float(np.linalg.norm(d)), 1e-9))))
    return out


def _limit_steps(x: np.ndarray, max_step: np.ndarray, passes: int = 4) -> np.ndarray:
    """Clip successive differences of ``x`` (T, k) to ``max_step`` with both endpoints pinned."""
    x = x.copy()
    for _ in range(passes):
        for t in range(1, len(x) - 1):
            x[t] = np.clip(x[t], x[t - 1] - max_step, x[t - 1] + max_step)
        for t in range(len(x) - 2, 0, -1):
            x[t] = np.clip(x[t], x[t + 1] - max_step, x[t + 1] + max_step)
    return x


def track_within_limits(goal: np.ndarray, start: np.ndarray, end: np.ndarray, max_step: np.ndarray) -> np.ndarray:
    """(T, k): from ``start``, follow ``goal`` (T, k) as closely as steps of at most ``max_step`` allow,
    while staying able to arrive at ``end`` on the last row (the time-optimal tracker with a pinned end).

    When ``end`` is further from ``start`` than T - 1 steps reach, the rows head straight for it
    and the last one is set to it regardless.
    """
    goal = np.asarray(goal, float)
    T = len(goal)
    x = np.empty_like(goal)
    x[0] = start
    for t in range(1, T):
        slack = (T - 1 - t) * max_step
        lo = np.maximum(x[t - 1] - max_step, end - slack)
        hi = np.minimum(x[t - 1] + max_step, end + slack)
        toward_end = x[t - 1] + np.clip(end - x[t - 1], -max_step, max_step)
        x[t] = np.where(lo <= hi, np.clip(goal[t], lo, hi), toward_end)
    x[-1] = end
    return x


def bearings_along(q_path: np.ndarray, base_idx: np.ndarray, point_xy: np.ndarray) -> np.ndarray:
    """(T,) bearing (rad) of ``point_xy`` from each waypoint's base, relative to its heading, continuous
    along the path and equal to the wrapped bearing at the last waypoint: a target that starts
    behind the robot gets a bearing beyond pi on the side from which the base's turn brings it round."""
    q_path = np.asarray(q_path, float)
    x, y, yaw = (q_path[:, int(i)] for i in base_idx)
    rel = np.unwrap(np.arctan2(point_xy[1] - y, point_xy[0] - x) - yaw)
    return rel - (rel[-1] - wrap_angle(float(rel[-1])))


def face_target_path(path: np.ndarray, point_xy: np.ndarray, is_valid: Callable[[float, float, float], bool],
                     spacing_m: float = 0.05, check_m: float = 0.02) -> np.ndarray:
    """The planned SE2 base path ``path`` (N, 3: x, y, yaw) with its headings turned towards ``point_xy``.

    A holonomic base need not face where it drives: the path is densified to ``spacing_m`` and
    every interior waypoint takes the heading at which the target has the bearing it will have at
    the goal (so the heading meets the goal's exactly). A waypoint whose turned heading collides
    keeps the planned one, and so do both ends of a segment whose interpolation (checked every
    ``check_m`` in x, y and yaw) collides; start and goal are the planned ones. Returns the path
    with continuous (unwrapped) headings, for :func:`~momagen.planning.motion.time_parametrize`,
    which slows the drive where the heading turns fast.
    """
    path = np.asarray(path, float)
    if len(path) < 2:
        return path.copy()
    dense = [path[:1]]
    for a, b in zip(path[:-1], path[1:]):
        d = b - a
        d[2] = wrap_angle(d[2])
        n = max(1, math.ceil(float(np.linalg.norm(d[:2])) / spacing_m))
        dense.append(a + np.outer(np.arange(1, n + 1) / n, d))
    planned = np.concatenate(dense)
    bearing = np.arctan2(point_xy[1] - planned[:, 1], point_xy[0] - planned[:, 0])
    turned = planned.copy()
    turned[:, 2] = bearing + wrap_angle(planned[-1, 2] - bearing[-1])
    turned[0, 2], turned[-1, 2] = planned[0, 2], planned[-1, 2]
    keep = np.array([not is_valid(*w) for w in turned])
    valid = lambda w: is_valid(float(w[0]), float(w[1]), float(w[2]))  # noqa: E731
    while True:  # a pass reverts the turned ends of every colliding segment, so this ends
        out = np.where(keep[:, None], planned, turned)
        bad = [k for k in range(len(out) - 1) if (keep[k] != keep[k + 1] or not keep[k])
               and not interpolate_check(valid, out[k], out[k + 1], check_m, yaw_index=2)]
        if not bad:
            break
        for k in bad:
            keep[k] = keep[k + 1] = True
    return unwrap_yaw(out, 2)


def aim_torso(kin: Kinematics, q_seed: np.ndarray, point_world: np.ndarray, bearing: float, rng: np.random.Generator,
              config: GazeConfig | None = None) -> np.ndarray:
    """Torso joints that aim the eyes at ``point_world`` from ``q_seed``'s base.

    ``bearing`` is the point's bearing from the base relative to its heading as
    :func:`bearings_along` gives it; beyond ``config.max_bearing_deg`` the eyes aim at a stand-in
    point at that bearing (same distance and height) instead. A local look-at solve does not turn
    far (from eyes looking away the descent stalls), so the aim is swept round from where the eyes
    look now in steps of at most ``config.sweep_step_deg``, each solve seeded with the one before;
    a step that does not turn the eyes closer to its aim ends the sweep there.
    """
    cfg = config or GazeConfig()
    spec = kin.spec
    idx = spec.group_indices("torso")
    point = np.asarray(point_world, float)
    x, y, yaw = (float(q_seed[int(i)]) for i in spec.group_indices("base"))
    r = float(np.hypot(point[0] - x, point[1] - y))
    limit = math.radians(cfg.max_bearing_deg)
    goal = float(np.clip(bearing, -limit, limit))
    axis = kin.fk(q_seed, spec.cameras[spec.head_camera].frame)[:3, 0]
    now = wrap_angle(math.atan2(axis[1], axis[0]) - yaw)
    n = max(1, math.ceil(abs(goal - now) / math.radians(cfg.sweep_step_deg)))
    q = np.array(q_seed, float)
    options = IKOptions(max_restarts=0, max_iters=30)
    for k in range(1, n + 1):
        b = now + (goal - now) * k / n
        aim = point if k == n and abs(bearing) <= limit else \
            np.array([x + r * math.cos(yaw + b), y + r * math.sin(yaw + b), point[2]])
        result = kin.solve_look_at(aim, q, rng, options=options)
        if gaze_angles(kin, result.q[None], aim)[0] >= gaze_angles(kin, q[None], aim)[0]:
            break
        q = result.q
    return q[idx].copy()


def gaze_torso_path(kin: Kinematics, q_path: np.ndarray, point_world: np.ndarray, rng: np.random.Generator,
                    dt_s: float, config: GazeConfig | None = None,
                    collides: Callable[[np.ndarray], bool] | None = None) -> np.ndarray:
    """``q_path`` (T, n) with the torso re-aimed at ``point_world`` along the way (soft visibility).

    Look-at solves every ``config.stride`` waypoints, each seeded with the previous solution so the
    torso moves continuously, linear in between. A target more than ``config.max_bearing_deg``
    round from the base heading (see :func:`bearings_along`) is aimed at through a stand-in point at
    that bearing, so the torso turns early towards the side the target will come into view from. The
    torso then tracks that aim as closely as ``velocity_scale`` x its velocity limits allow at
    ``dt_s`` per waypoint, starting and ending on ``q_path``'s first and last torso configurations
    (:func:`track_within_limits`), smoothed by a moving average and kept within the joint limits. Not
    calling it switches the soft constraint off. A look-at that does not improve on its seed keeps
    the seed (the gaze is a cost, not a constraint). With ``collides`` (a full configuration ->
    bool), rows where the re-aimed torso collides keep ``q_path``'s torso (:func:`clear_gaze_path`).
    """
    cfg = config or GazeConfig()
    q_path = np.asarray(q_path, float)
    out = q_path.copy()
    T = len(q_path)
    if T < 3:
        return out
    spec = kin.spec
    idx = spec.group_indices("torso")
    lo, hi = spec.limits(spec.joint_groups["torso"])
    point = np.asarray(point_world, float)
    rel = bearings_along(q_path, spec.group_indices("base"), point[:2])
    knots = sorted(set(range(0, T, cfg.stride)) | {T - 1})
    seed = q_path[0].copy()
    aimed = []
    for t in knots:
        seed[: idx[0]] = q_path[t, : idx[0]]  # the base of waypoint t, the torso of the last solution
        seed[idx] = aim_torso(kin, seed, point, float(rel[t]), rng, cfg)
        aimed.append(seed[idx].copy())
    gaze = np.column_stack([np.interp(np.arange(T), knots, np.asarray(aimed)[:, j]) for j in range(len(idx))])
    max_step = cfg.velocity_scale * spec.velocity_limits(spec.joint_groups["torso"]) * dt_s
    torso = track_within_limits(np.clip(gaze, lo, hi), q_path[0, idx], q_path[-1, idx], max_step)
    k = min(cfg.smoothing, T)
    if k > 1:
        pad = np.pad(torso, ((k // 2, k - 1 - k // 2), (0, 0)), mode="edge")
        smooth = np.stack([np.convolve(pad[:, j], np.ones(k) / k, mode="valid") for j in range(len(idx))], axis=1)
        smooth[0], smooth[-1] = torso[0], torso[-1]
        torso = _limit_steps(smooth, max_step)
    out[:, idx] = np.clip(torso, lo, hi)
    return out if collides is None else clear_gaze_path(out, q_path, idx, collides, max_step)


def clear_gaze_path(gaze: np.ndarray, plain: np.ndarray, idx: np.ndarray, collides: Callable[[np.ndarray], bool],
                    max_step: np.ndarray, tries: int = 4) -> np.ndarray:
    """``gaze`` (T, n) where it is collision free, ``plain`` around the rows where it is not.

    Both paths share their first and last rows and differ only in the joints ``idx``. Rows that
    collide are set to ``plain`` and the joints blend back to ``gaze`` over as many rows as the
    largest difference needs at ``max_step`` per row, then the steps are clipped to ``max_step``;
    the blended rows are checked again, up to ``tries`` rounds, after which ``plain`` is returned.
    Rows of ``plain`` itself are not checked (they are the fallback).
    """
    gaze, plain = np.asarray(gaze, float), np.asarray(plain, float)
    T = len(gaze)
    diff = gaze[:, idx] - plain[:, idx]
    ramp = max(1.0, float(np.max(np.abs(diff) / max_step)))
    rows = np.arange(T)
    blocked: list[int] = []
    for _ in range(tries):
        dist = np.abs(rows[:, None] - np.asarray(blocked)[None]).min(axis=1) if blocked else np.full(T, np.inf)
        w = np.clip(dist / ramp, 0.0, 1.0)[:, None]
        out = plain.copy()
        out[:, idx] = _limit_steps(plain[:, idx] + w * diff, max_step)
        bad = [t for t in range(T) if w[t, 0] > 0 and collides(out[t])]
        if not bad:
            return out
        blocked += bad
    return plain
