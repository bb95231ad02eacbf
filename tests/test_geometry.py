"""Transforms and quaternions against pinocchio's independent implementation."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from momagen.world.geometry import (
    T_from_xyyaw,
    T_from_xyz_rpy,
    T_inv,
    make_T,
    matrix_to_quat,
    pose_error,
    quat_to_matrix,
    rpy_to_matrix,
    wrap_angle,
    yaw_of,
)


def random_rotations(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q = rng.normal(size=4)
        out.append(quat_to_matrix(q / np.linalg.norm(q)))
    return out


def test_quaternion_round_trip_and_agrees_with_pinocchio():
    for R in random_rotations(200):
        q = matrix_to_quat(R)
        assert q[3] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
        np.testing.assert_allclose(quat_to_matrix(q), R, atol=1e-12)
        pq = pin.Quaternion(R)
        np.testing.assert_allclose(np.abs(q), np.abs([pq.x, pq.y, pq.z, pq.w]), atol=1e-12)


def test_rpy_matches_pinocchio():
    rng = np.random.default_rng(1)
    for _ in range(100):
        rpy = rng.uniform(-3, 3, size=3)
        np.testing.assert_allclose(rpy_to_matrix(*rpy), pin.rpy.rpyToMatrix(*rpy), atol=1e-12)


def test_inverse_and_errors():
    rng = np.random.default_rng(2)
    for R in random_rotations(50, seed=3):
        T = make_T(rng.normal(size=3), R=R)
        np.testing.assert_allclose(T_inv(T) @ T, np.eye(4), atol=1e-12)
    A = T_from_xyz_rpy((1, 2, 3), (0.0, 0.0, 0.1))
    B = T_from_xyz_rpy((1, 2, 3.5), (0.0, 0.0, 0.4))
    dp, dr = pose_error(A, B)
    assert dp == pytest.approx(0.5) and dr == pytest.approx(0.3)


def test_planar_helpers():
    T = T_from_xyyaw(1.0, -2.0, 2.5)
    assert yaw_of(T) == pytest.approx(2.5)
    assert float(wrap_angle(3 * math.pi)) == pytest.approx(-math.pi)
    assert float(wrap_angle(-0.5)) == pytest.approx(-0.5)
