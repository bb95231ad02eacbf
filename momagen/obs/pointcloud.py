"""Egocentric coloured point clouds: RGB-D images of several cameras fused in the robot base frame.

Each image is back-projected with its pinhole intrinsics and camera pose, the points of all images
are expressed in the robot base frame, cropped with an axis-aligned box in that frame (the task's
``pointcloud_crop``, see :mod:`momagen.taskspec.task`), and reduced to a fixed number of points by
farthest-point sampling (open3d's). Every point keeps its pixel's colour and segmentation label.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from momagen.sim_backends.base import CameraImage
from momagen.world.geometry import T_inv

FAR_MARGIN_M = 1e-3  # a depth this close to the far plane is a pixel where nothing was hit


@dataclass(frozen=True, eq=False)
class PointCloud:
    """N points in the robot base frame: ``xyz_base`` (N, 3) float32 m, ``rgb`` (N, 3) uint8 and
    ``seg`` (N,) int32 segmentation ids (:meth:`~momagen.sim_backends.base.SimBackend.object_id`,
    the robot's id; -1 only for the zero points of an empty cloud)."""

    xyz_base: np.ndarray
    rgb: np.ndarray
    seg: np.ndarray

    def __len__(self) -> int:
        return int(self.xyz_base.shape[0])


def backproject(image: CameraImage, far_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pixels of ``image`` that hit something as world points (M, 3) m, colours (M, 3) uint8 and
    segmentation ids (M,).

    Written with numpy rather than open3d's ``create_from_depth_image``: that one samples pixels at
    their corners (u = column) in the optical convention and drops the segmentation, while here
    pixel (row r, column c) is its centre (u, v) = (c + 0.5, r + 0.5) of :meth:`CameraSpec.intrinsics`
    and a camera looks along +x of its body frame (y left, z up)."""
    depth = np.asarray(image.depth_m, dtype=np.float64)
    h, w = depth.shape
    hit = (depth < far_m - FAR_MARGIN_M) & (image.segmentation >= 0)
    rows, cols = np.nonzero(hit)
    d = depth[rows, cols]
    K = image.K
    p_camera = np.column_stack([d, -(cols + 0.5 - K[0, 2]) * d / K[0, 0], -(rows + 0.5 - K[1, 2]) * d / K[1, 1]])
    T = np.asarray(image.T_world_camera, dtype=np.float64)
    p_world = p_camera @ T[:3, :3].T + T[:3, 3]
    return p_world, image.rgb[rows, cols], image.segmentation[rows, cols]


def fuse(images: Sequence[tuple[CameraImage, float]], T_world_base: np.ndarray,
         crop_base: tuple[Sequence[float], Sequence[float]], n_points: int) -> PointCloud:
    """The images (each with its camera's far plane, m) fused into ``n_points`` points in the base frame.

    Points outside the box ``crop_base`` = (min, max) corners (m, base frame) are dropped, then
    open3d's farthest-point sampling (starting from the first point: deterministic) picks
    ``n_points``. If fewer survive the crop, all of them are kept and repeated in order
    (0, 1, ..., M-1, 0, 1, ...) up to ``n_points``, so every frame has the same shape; if none
    survive, the cloud is ``n_points`` zeros with colour 0 and segmentation -1."""
    if n_points < 1:
        raise ValueError(f"n_points must be >= 1, got {n_points}")
    parts = [backproject(img, far) for img, far in images]
    p_world = np.concatenate([p for p, _, _ in parts])
    rgb = np.concatenate([c for _, c, _ in parts])
    seg = np.concatenate([s for _, _, s in parts]).astype(np.int32)
    T_base_world = T_inv(np.asarray(T_world_base, dtype=np.float64))
    p_base = p_world @ T_base_world[:3, :3].T + T_base_world[:3, 3]

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p_base))
    box = o3d.geometry.AxisAlignedBoundingBox(np.asarray(crop_base[0], float), np.asarray(crop_base[1], float))
    kept = np.asarray(box.get_point_indices_within_bounding_box(cloud.points), dtype=np.int64)
    if kept.size == 0:
        return PointCloud(np.zeros((n_points, 3), np.float32), np.zeros((n_points, 3), np.uint8),
                          np.full(n_points, -1, np.int32))
    kept.sort()
    if kept.size <= n_points:
        chosen = np.resize(kept, n_points)
    else:
        cropped = cloud.select_by_index(kept.tolist())
        # open3d's sampler returns points, not indices: each point's index rides along as its normal
        # (copied unchanged by the selection), so that colours and labels follow their points.
        cropped.normals = o3d.utility.Vector3dVector(np.repeat(kept[:, None].astype(np.float64), 3, axis=1))
        sampled = cropped.farthest_point_down_sample(n_points)
        chosen = np.asarray(sampled.normals)[:, 0].astype(np.int64)
    return PointCloud(p_base[chosen].astype(np.float32), np.ascontiguousarray(rgb[chosen]), seg[chosen])
