"""Rigid transforms as 4x4 numpy arrays and quaternions in (x, y, z, w) order.

Names carry frames: ``T_a_b`` maps coordinates in frame b to frame a, so
``T_world_eef = T_world_base @ T_base_eef``. These helpers are written with numpy rather than
scipy's Rotation because they sit on hot paths (a Rotation object costs ~20 us to build).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def quat_to_matrix(quat_xyzw: Sequence[float]) -> np.ndarray:
    """3x3 rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = quat_xyzw
    n = x * x + y * y + z * z + w * w
    s = 2.0 / n if n > 0 else 0.0
    return np.array([
        [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
        [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
        [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
    ])


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) with w >= 0 of a 3x3 rotation matrix."""
    m = R
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    out = np.array(q)
    out /= np.linalg.norm(out)
    return -out if out[3] < 0 else out


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), the URDF convention."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def make_T(position: Sequence[float] = (0.0, 0.0, 0.0), quat_xyzw: Sequence[float] | None = None,
           R: np.ndarray | None = None) -> np.ndarray:
    """4x4 transform from a position and either a quaternion or a rotation matrix."""
    T = np.eye(4)
    T[:3, 3] = position
    if quat_xyzw is not None:
        T[:3, :3] = quat_to_matrix(quat_xyzw)
    elif R is not None:
        T[:3, :3] = R
    return T


def T_from_xyz_rpy(xyz: Sequence[float], rpy: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    return make_T(xyz, R=rpy_to_matrix(*rpy))


def T_from_xyyaw(x: float, y: float, yaw_rad: float, z: float = 0.0) -> np.ndarray:
    """Planar pose (a base pose) as a 4x4 transform."""
    return make_T((x, y, z), R=rpy_to_matrix(0.0, 0.0, yaw_rad))


def T_to_pos_quat(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return T[:3, 3].copy(), matrix_to_quat(T[:3, :3])


def T_inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def yaw_of(T: np.ndarray) -> float:
    """Heading (rad) of a transform's x axis projected on the world xy plane."""
    return math.atan2(T[1, 0], T[0, 0])


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Angle wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def rotation_angle(R: np.ndarray) -> float:
    """Angle (rad) of a rotation matrix, in [0, pi]."""
    return math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Position (m) and orientation (rad) distance between two transforms."""
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), rotation_angle(T_a[:3, :3].T @ T_b[:3, :3])


def T_look_at(eye_world: Sequence[float], target_world: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera pose in the body convention (+x forward, +y left, +z up) at ``eye`` looking at ``target``."""
    eye, target = np.asarray(eye_world, float), np.asarray(target_world, float)
    x = target - eye
    x /= np.linalg.norm(x)
    y = np.cross(np.asarray(up, float), x)
    if np.linalg.norm(y) < 1e-9:  # looking straight up or down: any horizontal left axis will do
        y = np.cross((1.0, 0.0, 0.0), x)
    y /= np.linalg.norm(y)
    return make_T(eye, R=np.column_stack([x, y, np.cross(x, y)]))
