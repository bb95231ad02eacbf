"""Whether the eyes camera sees a target object: frustum maths, ray-cast occlusion, the paper's metric.

Two measures of one thing:

* **The paper's metric** (:func:`segmentation_visible`, :func:`navigation_visibility`): a frame
  counts as visible when the target has more than 0 pixels in the eyes camera's segmentation;
  the navigation score is the fraction of such frames. A render costs ~17 ms at 128 x 128 and
  ~34 ms at 256 x 256 in the apartment (TinyRenderer, 2-core CPU).
* **A ray-cast estimate** (:func:`visible_fraction`): ``n`` points sampled on the object's collision
  surfaces; a point counts when it lies in the camera frustum and the ray from the camera towards
  it hits the object before anything else. About 1 ms for 64 points, so samplers can afford it
  per candidate. A point on the far side of the object counts too (the first hit is the object
  itself): the estimate measures how much of the object is in view and not hidden by *other*
  bodies, which is what ">0 pixels" asks.

Camera frames use the body convention of :mod:`momagen.sim_backends.base` (+x forward, +y left,
+z up); pixel ``u`` grows to the right (-y) and ``v`` downwards (-z), with the pinhole matrix of
:meth:`~momagen.world.robot.CameraSpec.intrinsics`. Lengths in m, angles in rad.

Soft visibility during navigation: :func:`face_target_path` turns the (holonomic) base along its
planned path to keep the target at the bearing it will have on arrival, where that stays collision
free, and :func:`gaze_torso_path` re-aims the torso along the timed path with look-at solves;
:func:`gaze_angles` is its cost, the angle between the camera axis and the target.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from momagen.planning.kinematics import IKOptions, Kinematics
from momagen.planning.motion import interpolate_check, unwrap_yaw
from momagen.sim_backends.base import CameraImage, SimBackend
from momagen.world.bodies import BodySpec
from momagen.world.geometry import T_inv, T_look_at, wrap_angle
from momagen.world.robot import CameraSpec, RobotSpec

RAY_OVERSHOOT_M = 0.01  # rays end this far past their surface point, so that the point's own face is hit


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


# ---------------------------------------------------------------------------------------------- surfaces
def _shape_area(kind: str, size: tuple[float, ...]) -> float:
    if kind == "box":
        x, y, z = size
        return 2.0 * (x * y + y * z + z * x)
    if kind == "cylinder":
        r, h = size
        return 2.0 * math.pi * r * (r + h)
    if kind == "sphere":
        return 4.0 * math.pi * size[0] ** 2
    raise ValueError(f"unsupported shape '{kind}'; supported: box, cylinder, sphere")


def _sample_shape(kind: str, size: tuple[float, ...], n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) area-uniform points on one primitive's surface, in the shape frame."""
    if kind == "sphere":
        d = rng.normal(size=(n, 3))
        return size[0] * d / np.linalg.norm(d, axis=1, keepdims=True)
    if kind == "cylinder":
        r, h = size
        u = rng.uniform(size=(n, 3))
        on_side = u[:, 0] < h / (r + h)  # side area 2 pi r h against caps 2 pi r^2
        a = 2.0 * math.pi * u[:, 1]
        rho = np.where(on_side, r, r * np.sqrt(u[:, 2]))
        z = np.where(on_side, (u[:, 2] - 0.5) * h, np.where(u[:, 1] < 0.5, -h / 2, h / 2))
        return np.column_stack([rho * np.cos(a), rho * np.sin(a), z])
    half = np.asarray(size, float) / 2.0
    areas = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]])  # faces normal to x, y, z
    axis = rng.choice(3, size=n, p=areas / areas.sum())
    pts = rng.uniform(-half, half, size=(n, 3))
    pts[np.arange(n), axis] = np.where(rng.uniform(size=n) < 0.5, -1.0, 1.0) * half[axis]
    return pts


def object_surface_points(body: BodySpec, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) points on the surfaces of ``body``'s collision shapes, in the body frame (m).

    Area-weighted over shapes and faces (overlaps between shapes are not removed); a function of
    ``rng``'s state only. Bodies without collision shapes use their visual shapes.
    """
    shapes = [s for s in body.shapes if s.collide] or list(body.shapes)
    if n < 1 or not shapes:
        raise ValueError(f"need n >= 1 and a body with shapes; got n={n}, '{body.name}' with {len(shapes)} shapes")
    areas = np.array([_shape_area(s.kind, s.size) for s in shapes])
    counts = np.bincount(rng.choice(len(shapes), size=n, p=areas / areas.sum()), minlength=len(shapes))
    out = []
    for shape, k in zip(shapes, counts.tolist()):
        if k:
            p = _sample_shape(shape.kind, shape.size, k, rng)
            out.append(p @ shape.T_body_shape[:3, :3].T + shape.T_body_shape[:3, 3])
    return np.concatenate(out)


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """(N, 3) points from frame b to frame a."""
    return np.asarray(points_b, float) @ T_a_b[:3, :3].T + T_a_b[:3, 3]


# ---------------------------------------------------------------------------------------------- frustum
def project(points_world: np.ndarray, T_world_camera: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) as (u, v) and depth (N,) along the optical axis (+x) of world points.

    Pixel (row r, column c) covers u in [c, c + 1), v in [r, r + 1). Points behind the camera get
    depth <= 0 and meaningless (u, v).
    """
    p = transform_points(T_inv(np.asarray(T_world_camera, float)), points_world)
    depth = p[:, 0]
    safe = np.where(np.abs(depth) > 1e-12, depth, 1e-12)
    u = K[0, 0] * (-p[:, 1] / safe) + K[0, 2]
    v = K[1, 1] * (-p[:, 2] / safe) + K[1, 2]
    return np.column_stack([u, v]), depth


def in_frustum(points_world: np.ndarray, T_world_camera: np.ndarray, K: np.ndarray, width: int, height: int,
               near: float, far: float) -> np.ndarray:
    """(N,) bool: the point projects inside the ``width`` x ``height`` image with depth in [near, far] m."""
    uv, depth = project(points_world, T_world_camera, K)
    return (depth >= near) & (depth <= far) & (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)


# ---------------------------------------------------------------------------------------------- ray casts
def visible_mask(backend: SimBackend, camera_spec: CameraSpec, T_world_camera: np.ndarray, points_world: np.ndarray,
                 object_id: int, width: int = 128, height: int = 128) -> np.ndarray:
    """(N,) bool: the point is in the frustum and the ray to it hits body ``object_id`` first.

    Rays start on the near plane's distance from the camera (its own housing is clipped by the
    renderer too) and end :data:`RAY_OVERSHOOT_M` past the point. One batched ray cast.

    Right after ``load_scene`` the PyBullet backend's broadphase is stale (rays miss the upper part
    of objects) until a step or a state save; :func:`visibility_at` runs inside a state saver.
    """
    points_world = np.asarray(points_world, float).reshape(-1, 3)
    K = camera_spec.intrinsics(width, height)
    mask = in_frustum(points_world, T_world_camera, K, width, height, camera_spec.near, camera_spec.far)
    if not mask.any():
        return mask
    eye = np.asarray(T_world_camera, float)[:3, 3]
    pts = points_world[mask]
    d = pts - eye
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hits = backend.ray_cast(eye + camera_spec.near * d, pts + RAY_OVERSHOOT_M * d)
    mask[mask] = hits.body_id == object_id
    return mask


def sightlines(backend: SimBackend, eyes_world: np.ndarray, points_world: np.ndarray, object_id: int,
               near: float = 0.05) -> np.ndarray:
    """(N,) bool: from each of the eye positions ``eyes_world`` (N, 3), a ray to at least one of
    ``points_world`` (P, 3) hits body ``object_id`` first, that is, the target is in sight for eyes
    aimed at it. One batched cast of N x P rays starting ``near`` from the eye."""
    eyes = np.asarray(eyes_world, float).reshape(-1, 1, 3)
    pts = np.asarray(points_world, float).reshape(1, -1, 3)
    d = pts - eyes
    d /= np.maximum(np.linalg.norm(d, axis=2, keepdims=True), 1e-9)
    hits = backend.ray_cast((eyes + near * d).reshape(-1, 3), (pts + RAY_OVERSHOOT_M * d).reshape(-1, 3))
    return (hits.body_id == object_id).reshape(eyes.shape[0], pts.shape[1]).any(axis=1)


def visible_fraction(backend: SimBackend, camera_spec: CameraSpec, T_world_camera: np.ndarray,
                     points_world: np.ndarray, object_id: int, width: int = 128, height: int = 128) -> float:
    """Share of ``points_world`` (on the object's surface) that are in the frustum and unoccluded, in [0, 1].

    The denominator is every point, so an object half out of the image scores about 0.5.
    """
    mask = visible_mask(backend, camera_spec, T_world_camera, points_world, object_id, width, height)
    return float(mask.mean()) if mask.size else 0.0


def visibility_at(backend: SimBackend, spec: RobotSpec, qs: np.ndarray, object_name: str, points_body: np.ndarray,
                  aim_at_world: np.ndarray | None = None, width: int = 128, height: int = 128) -> np.ndarray:
    """(N,) :func:`visible_fraction` of ``object_name`` from the eyes camera with the robot at each of ``qs``.

    The robot is moved inside one state saver. With ``aim_at_world`` the camera keeps its position
    but is turned (upright) towards that point: an estimate of what a look-at of the torso would see.
    """
    qs = np.asarray(qs, float).reshape(-1, len(spec.joint_names))
    cam = spec.cameras[spec.head_camera]
    oid = backend.object_id(object_name)
    out = np.zeros(len(qs))
    with backend.state_saver():
        points_world = transform_points(backend.object_pose(object_name), points_body)
        for i, q in enumerate(qs):
            backend.set_robot_q(q)
            T_world_camera = backend.link_pose(cam.frame)
            if aim_at_world is not None:
                T_world_camera = T_look_at(T_world_camera[:3, 3], aim_at_world)
            out[i] = visible_fraction(backend, cam, T_world_camera, points_world, oid, width, height)
    return out


def make_visibility_fn(backend: SimBackend, spec: RobotSpec, object_name: str, points_body: np.ndarray,
                       width: int = 128, height: int = 128) -> Callable[[np.ndarray], float]:
    """A function ``q -> visible fraction`` of ``object_name`` from the eyes camera (the world is restored)."""
    return lambda q: float(visibility_at(backend, spec, q, object_name, points_body, None, width, height)[0])


# ---------------------------------------------------------------------------------------------- the metric
def segmentation_pixels(image: CameraImage, object_id: int) -> int:
    """Number of pixels of body ``object_id`` in a rendered segmentation."""
    return int(np.count_nonzero(image.segmentation == object_id))


def segmentation_visible(image: CameraImage, object_id: int) -> bool:
    """The paper's per-frame visibility: the object has more than 0 pixels in the segmentation."""
    return segmentation_pixels(image, object_id) > 0


def _frames(q_path: np.ndarray, spec: RobotSpec, every: int) -> tuple[np.ndarray, np.ndarray]:
    q_path = np.asarray(q_path, float)
    if q_path.ndim != 2 or q_path.shape[1] != len(spec.joint_names):
        raise ValueError(f"q_path must be (T, {len(spec.joint_names)}) in joint_names order, got {q_path.shape}")
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    index = np.arange(0, len(q_path), every)
    return q_path, index


def navigation_visibility_frames(backend: SimBackend, spec: RobotSpec, q_path: np.ndarray, object_name: str,
                                 every: int = 1, width: int | None = None,
                                 height: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frame indices ``0, every, 2 every, ...`` of ``q_path`` and whether each shows the object (> 0 pixels)."""
    q_path, index = _frames(q_path, spec, every)
    oid = backend.object_id(object_name)
    seen = np.zeros(len(index), bool)
    with backend.state_saver():
        for k, t in enumerate(index):
            backend.set_robot_q(q_path[t])
            seen[k] = segmentation_visible(backend.render(spec.head_camera, width, height), oid)
    return index, seen


def navigation_visibility(backend: SimBackend, spec: RobotSpec, q_path: np.ndarray, object_name: str,
                          every: int = 1, width: int | None = None, height: int | None = None) -> tuple[float, int]:
    """The paper's navigation-visibility metric: (fraction of frames showing the target, frames rendered).

    The robot is set along the recorded path ``q_path`` (T, n) inside a state saver (objects stay
    where they are now) and the eyes camera is rendered at frames ``0, every, 2 every, ...``: with
    ``every`` > 1 the fraction is over that subsample, ``ceil(T / every)`` renders. Image size
    defaults to the camera spec's.
    """
    index, seen = navigation_visibility_frames(backend, spec, q_path, object_name, every, width, height)
    return (float(seen.mean()) if len(seen) else 0.0), len(index)


def navigation_visibility_raycast_frames(backend: SimBackend, spec: RobotSpec, q_path: np.ndarray, object_name: str,
                                         rng: np.random.Generator, every: int = 1, n_points: int = 64,
                                         width: int = 128, height: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """Frame indices and the ray-cast estimate of each frame's visible fraction (see :func:`visibility_at`)."""
    q_path, index = _frames(q_path, spec, every)
    points = object_surface_points(backend.scene.body(object_name), n_points, rng)
    return index, visibility_at(backend, spec, q_path[index], object_name, points, None, width, height)


def navigation_visibility_raycast(backend: SimBackend, spec: RobotSpec, q_path: np.ndarray, object_name: str,
                                  rng: np.random.Generator, every: int = 1, n_points: int = 64, width: int = 128,
                                  height: int = 128) -> tuple[float, int]:
    """Ray-cast estimate of :func:`navigation_visibility`, ~30x cheaper: a frame counts when at least one
    of ``n_points`` surface points is in the frustum and unoccluded. Returns (fraction, frames evaluated)."""
    index, fractions = navigation_visibility_raycast_frames(backend, spec, q_path, object_name, rng, every, n_points,
                                                            width, height)
    return (float((fractions > 0).mean()) if len(index) else 0.0), len(index)


# ---------------------------------------------------------------------------------------------- soft gaze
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
