"""PyBullet's CPU TinyRenderer as a :class:`~momagen.sim_backends.base.CameraImage` source.

Shared by the PyBullet backend (rendering its own physics client) and by the PyBullet mirror that
renders for backends without a working renderer (:mod:`momagen.sim_backends.pybullet_mirror`).
Only the TinyRenderer works without a GPU (EGL renders blank images); shadows are off.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from momagen.errors import MomagenError
from momagen.sim_backends.base import CameraImage, Window


def check_view(T_world_camera: np.ndarray, width: int, height: int) -> np.ndarray:
    """``T_world_camera`` as a 4x4 float array; a :class:`MomagenError` for a bad pose or image size."""
    T = np.asarray(T_world_camera, dtype=float)
    if T.shape != (4, 4):
        raise MomagenError(f"render_view: T_world_camera must be 4x4, got shape {T.shape}")
    if not (isinstance(width, int) and isinstance(height, int) and width > 0 and height > 0):
        raise MomagenError(f"render_view: width and height must be positive integers, got {width}x{height}")
    return T


def check_window(window: Window | None, width: int, height: int) -> Window:
    """``window`` (row, column, rows, columns) checked to lie in a ``width`` x ``height`` image; None: all of it."""
    if window is None:
        return (0, 0, height, width)
    r0, c0, rows, cols = (int(v) for v in window)
    if rows < 1 or cols < 1 or r0 < 0 or c0 < 0 or r0 + rows > height or c0 + cols > width:
        raise MomagenError(f"render_view: window {tuple(window)} (row, column, rows, columns) must be a non-empty "
                           f"part of the {width}x{height} image")
    return (r0, c0, rows, cols)


def render_tiny(client: int, T_world_camera: np.ndarray, fov_y_deg: float, width: int, height: int,
                near: float, far: float, window: Window | None = None) -> CameraImage:
    """Render client ``client`` from a camera in the body convention (+x forward, +z up); segmentation
    holds PyBullet body unique ids (-1 background).

    With ``window`` = (row, column, rows, columns) only that part of the ``width`` x ``height``
    image is rendered (an off-axis frustum: its pixels sample the rays of the same pixels of the
    whole image, and ``K`` is the whole image's shifted to the window's corner). The TinyRenderer's
    time grows with the pixels it fills, so a window around a small object costs a fraction of the
    whole image."""
    T = check_view(T_world_camera, width, height)
    r0, c0, rows, cols = check_window(window, width, height)
    eye, forward, up = T[:3, 3], T[:3, 0], T[:3, 2]
    view = p.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), up.tolist(), physicsClientId=client)
    proj = list(p.computeProjectionMatrixFOV(fov_y_deg, width / height, near, far, physicsClientId=client))
    # The TinyRenderer samples pixel (row r, column c) at (u, v) = (c, r + 1) of the pinhole
    # convention; shifting the image half a pixel in NDC puts the samples on pixel centres,
    # so that K below is exact (measured against ray casts to < 0.1 mm).
    proj[8] += 1.0 / width
    proj[9] += 1.0 / height
    # The window: NDC scaled by the image over the window and shifted so that the window's pixel
    # (r, c) is the image's (r0 + r, c0 + c) (x grows with columns, y against rows).
    sx, sy = width / cols, height / rows
    proj[0], proj[8] = sx * proj[0], sx * proj[8] - (sx - 1.0 - 2.0 * c0 / cols)
    proj[5], proj[9] = sy * proj[5], sy * proj[9] - (1.0 - sy + 2.0 * r0 / rows)
    _, _, rgba, zbuf, seg = p.getCameraImage(cols, rows, view, proj, shadow=0, renderer=p.ER_TINY_RENDERER,
                                             physicsClientId=client)
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(rows, cols, 4)[..., :3].copy()
    z = np.asarray(zbuf, dtype=np.float64).reshape(rows, cols)
    depth = (far * near / (far - (far - near) * z)).astype(np.float32)
    fy = 0.5 * height / math.tan(math.radians(fov_y_deg) / 2.0)
    K = np.array([[fy, 0.0, width / 2.0 - c0], [0.0, fy, height / 2.0 - r0], [0.0, 0.0, 1.0]])
    return CameraImage(rgb, depth, np.asarray(seg, dtype=np.int32).reshape(rows, cols), K, T.copy())


def check_rays(origins: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``origins`` and ``ends`` as (N, 3) float arrays, or a :class:`MomagenError`."""
    o, e = np.asarray(origins, dtype=float), np.asarray(ends, dtype=float)
    if o.ndim != 2 or o.shape[1] != 3 or o.shape != e.shape:
        raise MomagenError(f"ray_cast: origins and ends must both be (N, 3), got {o.shape} and {e.shape}")
    return o, e
