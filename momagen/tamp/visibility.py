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

Keeping the target in sight while driving (the soft constraint) is :mod:`.gaze`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from momagen.sim_backends.base import CameraImage, SimBackend, Window
from momagen.world.bodies import BodySpec, shape_bounds
from momagen.world.geometry import T_inv, T_look_at, make_T
from momagen.world.robot import CameraSpec, RobotSpec

RAY_OVERSHOOT_M = 0.01  # rays end this far past their surface point, so that the point's own face is hit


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

    The robot is moved in one look (:meth:`~momagen.sim_backends.base.SimBackend.looking`). With
    ``aim_at_world`` the camera keeps its position but is turned (upright) towards that point: an
    estimate of what a look-at of the torso would see.
    """
    qs = np.asarray(qs, float).reshape(-1, len(spec.joint_names))
    cam = spec.cameras[spec.head_camera]
    oid = backend.object_id(object_name)
    out = np.zeros(len(qs))
    with backend.looking() as world:
        points_world = transform_points(world.object_pose(object_name), points_body)
        for i, q in enumerate(qs):
            world.set_robot_q(q)
            T_world_camera = world.link_pose(cam.frame)
            if aim_at_world is not None:
                T_world_camera = T_look_at(T_world_camera[:3, 3], aim_at_world)
            out[i] = visible_fraction(world, cam, T_world_camera, points_world, oid, width, height)
    return out


def make_visibility_fn(backend: SimBackend, spec: RobotSpec, object_name: str, points_body: np.ndarray,
                       width: int = 128, height: int = 128) -> Callable[[np.ndarray], float]:
    """A function ``q -> visible fraction`` of ``object_name`` from the eyes camera (in a look: the run is untouched)."""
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


def body_corners(body: BodySpec) -> np.ndarray:
    """(8 S, 3) corners of the bounding boxes of every shape of ``body`` (visual-only ones too: they
    render with its segmentation id), in its own frame (m)."""
    boxes = [shape_bounds(s) for s in body.shapes]
    return np.array([[lo[0] if i & 1 else hi[0], lo[1] if i & 2 else hi[1], lo[2] if i & 4 else hi[2]]
                     for lo, hi in boxes for i in range(8)], float).reshape(-1, 3)


def object_window(corners_world: np.ndarray, T_world_camera: np.ndarray, camera_spec: CameraSpec, width: int,
                  height: int) -> Window | None:
    """The part (row, column, rows, columns) of a ``width`` x ``height`` eyes image that holds every
    pixel an object with these bounding-box corners can cover; None when it covers none (behind the
    camera, past the far plane or out of the image). A pixel shows the object only if its centre
    projects inside the object's outline, which lies inside the corners' projected box; one pixel
    more on each side absorbs the rasteriser's rounding. A corner nearer than the near plane (the
    projection of a box around the camera is unbounded) gives the whole image."""
    K = camera_spec.intrinsics(width, height)
    uv, depth = project(corners_world, T_world_camera, K)
    if np.all(depth > camera_spec.far):
        return None
    if np.any(depth < camera_spec.near):
        return (0, 0, height, width)
    c0 = max(0, math.floor(uv[:, 0].min() - 0.5) - 1)
    c1 = min(width, math.ceil(uv[:, 0].max() - 0.5) + 2)
    r0 = max(0, math.floor(uv[:, 1].min() - 0.5) - 1)
    r1 = min(height, math.ceil(uv[:, 1].max() - 0.5) + 2)
    return (r0, c0, r1 - r0, c1 - c0) if r1 > r0 and c1 > c0 else None


def shows_object(backend: SimBackend, spec: RobotSpec, object_name: str, corners_body: np.ndarray,
                 width: int | None = None, height: int | None = None) -> bool:
    """The paper's per-frame test (the eyes segmentation has a pixel of the object) where the world
    is now, rendering only :func:`object_window` of the image: the same answer as the whole image
    for a fraction of its cost (an object far or out of view costs no render at all)."""
    cam = spec.cameras[spec.head_camera]
    w, h = width or cam.width, height or cam.height
    T_world_camera = backend.link_pose(cam.frame)
    window = object_window(transform_points(backend.object_pose(object_name), corners_body), T_world_camera, cam, w, h)
    if window is None:
        return False
    return segmentation_visible(backend.render(spec.head_camera, w, h, window), backend.object_id(object_name))


def recorded_navigation_visibility(backend: SimBackend, spec: RobotSpec, q: np.ndarray,
                                   object_poses: dict[str, np.ndarray], frames: dict[int, str],
                                   width: int | None = None, height: int | None = None) -> list[bool]:
    """:func:`shows_object` at each recorded step of ``frames`` (step -> target), the robot at
    ``q[step]`` and every object of ``object_poses`` (name -> (T, 7) position and quaternion xyzw)
    teleported to that step (no physics step: the run's own states, not a re-run). The world is
    not changed (one look)."""
    corners = {name: body_corners(backend.scene.body(name)) for name in set(frames.values())}
    seen = []
    with backend.looking() as world:
        for t, target in sorted(frames.items()):
            world.set_robot_q(q[t])
            for name, poses in object_poses.items():
                world.set_object_pose(name, make_T(poses[t][:3], poses[t][3:7]))
            seen.append(shows_object(world, spec, target, corners[target], width, height))
    return seen


def navigation_visibility_frames(backend: SimBackend, spec: RobotSpec, q_path: np.ndarray, object_name: str,
                                 every: int = 1, width: int | None = None,
                                 height: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frame indices ``0, every, 2 every, ...`` of ``q_path`` and whether each shows the object (> 0 pixels)."""
    q_path, index = _frames(q_path, spec, every)
    oid = backend.object_id(object_name)
    seen = np.zeros(len(index), bool)
    with backend.looking() as world:
        for k, t in enumerate(index):
            world.set_robot_q(q_path[t])
            seen[k] = segmentation_visible(world.render(spec.head_camera, width, height), oid)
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
