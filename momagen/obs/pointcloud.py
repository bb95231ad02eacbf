"""Egocentric coloured point clouds: RGB-D images of several cameras fused in the robot base frame.

Each image is back-projected with its pinhole intrinsics and camera pose, the points of all images
are expressed in the robot base frame, cropped with an axis-aligned box in that frame (the task's
``pointcloud_crop``, see :mod:`momagen.taskspec.task`), thinned on a voxel grid (one source point
per occupied voxel) and reduced to a fixed number of points by farthest-point sampling.
Every point is one of the back-projected pixels and keeps that pixel's colour and segmentation label.

The sampler is fpsample's QuickFPS (``bucket_fps_kdline_sampling``): exact farthest-point sampling
(every pick is a point farthest from those picked before it, to float32 rounding: within 2e-9 m on
pick_cup's frames, tested; ties may be broken otherwise than the textbook O(N x n) loop would),
found with a k-d tree's buckets instead of a pass over every input point per output point. It
replaced open3d's ``farthest_point_down_sample``, which is that loop and costs about 1.7 ns x input
points x output points on one core (2025-12, this repository's 2-core machine): with 4,096 output
points it costs 28 ms even on the smallest input that needs sampling (4,097 points) and 90 ms on
a median frame, more than the 40 ms a frame may cost with its three renders; QuickFPS takes about
4-6 ms on the same frames. Its first point is fixed by its k-d tree (``start_idx=0`` indexes the
tree's order, not the input's), so the sample is deterministic.

The voxel step is there for speed too: on pick_cup's source demo at 128 px (every 8th of 654
steps: 82 frames) the crop keeps 14,640-38,815 points per frame (median 24,126); 5 mm voxels keep
3,836-22,237 (median 12,872), at least 4,096 in 80 of the 82 frames (2.5 mm: 82 of 82 but a median
of 14,341; 10 mm: 73 of 82, median 10,993). Most of what the voxels merge is the wrist cameras'
dense view of nearby surfaces; the eyes' pixels are about 1 cm apart on the table already.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from momagen.sim_backends.base import CameraImage
from momagen.world.geometry import T_inv

FAR_MARGIN_M = 1e-3  # a depth this close to the far plane is a pixel where nothing was hit
VOXEL_M = 0.005  # default voxel edge (m) before farthest-point sampling; measured above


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


def voxel_representatives(p_base: np.ndarray, origin_base: np.ndarray, voxel_m: float) -> np.ndarray:
    """Indices (sorted) into ``p_base`` (M, 3) of one point per occupied voxel: the lowest index of
    each cube of edge ``voxel_m`` (m) of the grid whose corner is ``origin_base`` (the crop box's
    min corner, so the grid is fixed in the base frame).

    A source point rather than the voxel's mean, so that it lies on a surface and its colour and
    label are its pixel's; the lowest index, so that the result depends on the points alone (not
    on a hash table's order). Written with numpy: open3d's ``voxel_down_sample_and_trace`` gives
    the same voxels but returns each voxel's members as Python lists (~100 ms a frame here, numpy
    ~3 ms)."""
    cell = np.floor((p_base - origin_base) / voxel_m).astype(np.int64)
    cell -= cell.min(axis=0)
    dims = cell.max(axis=0) + 1
    if float(np.prod(dims.astype(float))) < 2.0 ** 62:
        _, first = np.unique((cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2], return_index=True)
    else:  # a voxel tiny for its box: the packed key would overflow
        _, first = np.unique(cell, axis=0, return_index=True)
    return np.sort(first)


def farthest_points(points: np.ndarray, n: int) -> np.ndarray:
    """Indices of ``n`` of ``points`` (M, 3), M > n, chosen by exact farthest-point sampling (see the
    module's docstring), in the order they were picked."""
    import fpsample  # here, not at the top: only point clouds need it

    height = min(5, int(np.log2(len(points))))  # buckets of 2^5 points: QuickFPS's choice for this size
    return np.asarray(fpsample.bucket_fps_kdline_sampling(points, n, h=height, start_idx=0), dtype=np.int64)


def fuse(images: Sequence[tuple[CameraImage, float]], T_world_base: np.ndarray,
         crop_base: tuple[Sequence[float], Sequence[float]], n_points: int, voxel_m: float = VOXEL_M) -> PointCloud:
    """The images (each with its camera's far plane, m) fused into ``n_points`` points in the base frame.

    Points outside the box ``crop_base`` = (min, max) corners (m, base frame) are dropped; if more
    than ``n_points`` survive, the points are thinned to one per voxel of edge ``voxel_m`` (m; 0: no
    thinning, see :func:`voxel_representatives`), then farthest-point sampling
    (:func:`farthest_points`) picks ``n_points``. If fewer than ``n_points`` voxels are
    occupied, the sampling runs on all cropped points instead. If fewer than ``n_points`` survive the
    crop, all of them are kept and repeated in order (0, 1, ..., M-1, 0, 1, ...) up to ``n_points``,
    so every frame has the same shape; if none survive, the cloud is ``n_points`` zeros with colour
    0 and segmentation -1."""
    if n_points < 1:
        raise ValueError(f"n_points must be >= 1, got {n_points}")
    if not voxel_m >= 0.0:
        raise ValueError(f"voxel_m must be >= 0, got {voxel_m}")
    import open3d as o3d  # here, not at the top: it takes ~1 s, and momagen.search imports this package

    parts = [backproject(img, far) for img, far in images]
    p_world = np.concatenate([p for p, _, _ in parts])
    rgb = np.concatenate([c for _, c, _ in parts])
    seg = np.concatenate([s for _, _, s in parts]).astype(np.int32)
    T_base_world = T_inv(np.asarray(T_world_base, dtype=np.float64))
    p_base = p_world @ T_base_world[:3, :3].T + T_base_world[:3, 3]

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p_base))
    lo = np.asarray(crop_base[0], float)
    box = o3d.geometry.AxisAlignedBoundingBox(lo, np.asarray(crop_base[1], float))
    kept = np.asarray(box.get_point_indices_within_bounding_box(cloud.points), dtype=np.int64)
    if kept.size == 0:
        return PointCloud(np.zeros((n_points, 3), np.float32), np.zeros((n_points, 3), np.uint8),
                          np.full(n_points, -1, np.int32))
    kept.sort()
    if kept.size <= n_points:
        chosen = np.resize(kept, n_points)
    else:
        if voxel_m > 0.0:
            thinned = kept[voxel_representatives(p_base[kept], lo, voxel_m)]
            if thinned.size >= n_points:
                kept = thinned
        chosen = kept[farthest_points(p_base[kept], n_points)]
    return PointCloud(p_base[chosen].astype(np.float32), np.ascontiguousarray(rgb[chosen]), seg[chosen])
