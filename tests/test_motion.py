"""Tests of momagen.planning.motion: toy mazes with geometric validity, failure reasons, the time law,
and the real robot in the apartment (base across the room, left arm to the dining table)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from momagen.planning.collision import CollisionWorld
from momagen.planning.kinematics import Kinematics
from momagen.planning.motion import (
    PlanResult,
    base_validity,
    interpolate_check,
    joint_validity,
    plan_base,
    plan_joints,
    time_parametrize,
)
from momagen.world.geometry import wrap_angle
from momagen.world.robot import RobotSpec, load_robot
from momagen.world.scene import load_scene

APARTMENT = Path(__file__).resolve().parents[1] / "momagen" / "scenes" / "apartment.yaml"
ROOM_XY = ((-3.95, 3.95), (-2.95, 2.95))
MAZE_XY = ((-2.0, 2.0), (-2.0, 2.0))
NEAR_TABLE_BASE = (2.2, -1.0, -math.pi / 2)  # facing the dining table, base under its top
LEFT_ARM_OVER_TABLE = np.array([1.26, -0.01, -0.74, -1.07, -0.51, -0.39])  # eef ~0.2 m above the top


def maze_free(x: float, y: float, yaw: float = 0.0) -> bool:
    """Two walls 0.2 m thick: x = -0.5 open only at the top, x = 0.5 open only at the bottom."""
    return not ((abs(x + 0.5) < 0.1 and y < 1.2) or (abs(x - 0.5) < 0.1 and y > -1.2))


def path_valid(is_valid, path: np.ndarray, resolution: float, yaw_index: int | None = None) -> bool:
    return bool(is_valid(path[0])) and all(interpolate_check(is_valid, a, b, resolution, yaw_index)
                                           for a, b in zip(path[:-1], path[1:]))


def check_endpoints(result: PlanResult, start, goal, yaw_index: int | None = None) -> None:
    assert result.success and result.failure is None, result.reason
    np.testing.assert_allclose(result.path[0], start)
    end = result.path[-1].copy()
    if yaw_index is not None:
        end[yaw_index] = goal[yaw_index] + wrap_angle(end[yaw_index] - goal[yaw_index])
    np.testing.assert_allclose(end, goal, atol=1e-9)


def test_interpolate_check_spacing_and_order() -> None:
    seen: list[np.ndarray] = []
    a, b = np.zeros(2), np.array([0.3, 0.4])
    assert interpolate_check(lambda p: seen.append(p) or True, a, b, 0.1)
    ts = sorted(float(np.linalg.norm(p)) / 0.5 for p in seen)
    np.testing.assert_allclose(ts, np.arange(1, 6) / 5)  # a excluded, b included, steps <= 0.1
    np.testing.assert_allclose(seen[0], b)  # coarse to fine: the far end first
    assert not interpolate_check(lambda p: p[0] < 0.2, a, b, 0.1)
    calls = []
    assert interpolate_check(lambda p: calls.append(p) or True, np.array([0, 0, 3.0]), np.array([0, 0, -3.0]), 0.05, 2)
    assert len(calls) == math.ceil((2 * math.pi - 6) / 0.05)  # the short way through pi


def test_base_maze_solved_collision_free_and_deterministic() -> None:
    start, goal = (-1.5, 0.0, 0.0), (1.5, 0.0, 2.0)
    result = plan_base(maze_free, start, goal, MAZE_XY, max_checks=40_000, rng_seed=7)
    check_endpoints(result, start, goal, 2)
    assert result.reason == "rrtconnect" and len(result.path) >= 4  # around both walls
    assert path_valid(lambda p: maze_free(*p), result.path, 0.005, 2)
    again = plan_base(maze_free, start, goal, MAZE_XY, max_checks=40_000, rng_seed=7)
    np.testing.assert_array_equal(again.path, result.path)
    traj = time_parametrize(result.path, np.array([0.6, 0.6, 1.2]), dt=0.05, yaw_index=2)
    assert all(maze_free(*p) for p in traj)


def test_direct_fast_path_when_free() -> None:
    result = plan_base(maze_free, (-1.8, -1.5, 3.0), (-1.8, 1.5, -3.0), MAZE_XY, rng_seed=0)
    assert result.reason == "direct" and result.path.shape == (2, 3)
    assert result.path[-1, 2] == pytest.approx(3.0 + (2 * math.pi - 6.0))  # yaw continuous, short way
    q0, q1 = np.zeros(7), np.full(7, 0.5)
    joints = plan_joints(lambda q: True, q0, q1, -np.ones(7), np.ones(7), rng_seed=0)
    assert joints.reason == "direct" and joints.time_s < 0.1
    np.testing.assert_array_equal(joints.path, np.stack([q0, q1]))


def test_invalid_start_and_goal_reasons() -> None:
    bad_start = plan_base(maze_free, (-0.5, 0.0, 0.0), (1.5, 0.0, 0.0), MAZE_XY, rng_seed=0)
    bad_goal = plan_base(maze_free, (-1.5, 0.0, 0.0), (0.5, 0.0, 0.0), MAZE_XY, rng_seed=0)
    outside = plan_base(maze_free, (-1.5, 0.0, 0.0), (2.5, 0.0, 0.0), MAZE_XY, rng_seed=0)
    assert (bad_start.failure, bad_start.reason) == ("base_plan", "start in collision")
    assert (bad_goal.failure, bad_goal.reason) == ("base_plan", "goal in collision")
    assert outside.failure == "base_plan" and "goal" in outside.reason and "bounds" in outside.reason
    assert not bad_start.success and bad_start.path.shape == (0, 3)

    def free(q: np.ndarray) -> bool:
        return bool(np.linalg.norm(q - 0.5) > 0.2)

    lo, hi = -np.ones(3), np.ones(3)
    start = plan_joints(free, np.full(3, 0.5), np.zeros(3), lo, hi, rng_seed=0)
    goal = plan_joints(free, np.zeros(3), np.full(3, 0.55), lo, hi, rng_seed=0)
    limits = plan_joints(free, np.zeros(3), np.array([0.0, 1.2, 0.0]), lo, hi, rng_seed=0)
    assert (start.failure, start.reason) == ("arm_other", "start in collision")
    assert (goal.failure, goal.reason) == ("arm_other", "goal in collision")
    assert limits.failure == "arm_other" and "goal outside joint limits (joint 1" in limits.reason


def test_joint_maze_and_unreachable_goal() -> None:
    def free(q: np.ndarray) -> bool:  # a slab |q0| < 0.2 with a window only where q1 > 0.7
        return not (abs(q[0]) < 0.2 and q[1] < 0.7)

    lo, hi = -np.ones(7), np.ones(7)
    q0, q1 = np.full(7, -0.5), np.full(7, 0.5)
    q0[1] = q1[1] = -0.5
    result = plan_joints(free, q0, q1, lo, hi, max_checks=40_000, rng_seed=3)
    check_endpoints(result, q0, q1)
    assert result.reason == "rrtconnect" and path_valid(free, result.path, 0.005)
    assert np.all(result.path >= lo) and np.all(result.path <= hi)
    np.testing.assert_array_equal(plan_joints(free, q0, q1, lo, hi, max_checks=40_000, rng_seed=3).path, result.path)

    def caged(q: np.ndarray) -> bool:  # the goal sits inside a closed shell
        return not 0.1 < np.max(np.abs(q - q1)) < 0.2

    calls = []

    def counted_caged(q: np.ndarray) -> bool:
        calls.append(q.copy())
        return caged(q)

    failed = plan_joints(counted_caged, q0, q1, lo, hi, max_checks=2_000, rng_seed=0)
    assert (failed.success, failed.failure) == (False, "arm_plan") and "no path" in failed.reason
    first, calls[:] = list(calls), []
    plan_joints(counted_caged, q0, q1, lo, hi, max_checks=2_000, rng_seed=0)
    # The budget is a count: a search that runs out of it checks the very same states again.
    assert 2_000 <= len(first) < 2_100 and len(calls) == len(first)
    np.testing.assert_array_equal(np.array(calls), np.array(first))


def test_time_parametrize_limits_waypoints_and_ramps() -> None:
    path = np.array([[0.0, 0.0, 0.0], [1.0, 0.2, -0.5], [1.2, 1.0, 0.4], [1.2, 1.0, 0.4], [0.0, 0.5, 0.0]])
    vel, dt, scale = np.array([2.0, 1.0, 0.5]), 0.05, 0.8
    traj = time_parametrize(path, vel, dt, speed_scale=scale, max_step=None)
    np.testing.assert_array_equal(traj[0], path[0])
    np.testing.assert_array_equal(traj[-1], path[-1])
    step = np.abs(np.diff(traj, axis=0))
    assert np.all(step / dt <= vel * scale + 1e-9)
    for waypoint in path:  # the polyline is followed, so each waypoint is within a step of a sample
        assert np.min(np.linalg.norm(traj - waypoint, axis=1)) <= np.linalg.norm(vel * scale * dt)
    # from rest to rest, and no joint accelerates faster than cap / ramp_s anywhere: at the path's
    # bends too, where one segment's velocity hands over to the next's (a jump there would be one
    # step's worth of the whole velocity change)
    with_rests = np.vstack([traj[:1], traj, traj[-1:]])
    accel = np.abs(np.diff(with_rests, n=2, axis=0)) / dt**2
    assert np.all(accel <= 1.05 * vel * scale / 0.3), accel.max(axis=0) / (vel * scale / 0.3)
    fine = time_parametrize(path, vel, dt=1 / 30)
    assert np.max(np.abs(np.diff(fine, axis=0))) <= 0.01 and len(fine) > len(traj)
    tiny = time_parametrize(np.array([[0.0], [1e-3]]), np.array([1.0]), dt)
    assert tiny[0, 0] == 0.0 and tiny[-1, 0] == 1e-3
    assert np.all(np.abs(np.diff(np.vstack([tiny[:1], tiny, tiny[-1:]]), n=2, axis=0)) / dt**2 <= 0.8 / 0.3)


def test_a_turn_then_a_drive_slows_down_at_the_corner() -> None:
    # The base turns in place, then drives: its yaw rate must fall before the drive takes over,
    # not in one control step (a held object was thrown out of the fingers by such a jump).
    vel, dt = np.array([0.6, 0.6, 1.0]), 1 / 30
    traj = time_parametrize(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.5], [1.0, 0.0, 1.5]]), vel, dt, speed_scale=1.0)
    speed = np.diff(traj, axis=0) / dt
    corner = int(np.argmax(speed[:, 0] > 1e-9))  # the first step with forward motion
    assert np.abs(speed[corner - 1, 2]) <= vel[2] * dt / 0.3 * 1.05  # the turn has all but stopped
    assert np.max(np.abs(np.diff(speed, axis=0)) / dt) <= 1.05 * np.max(vel) / 0.3


def test_time_parametrize_wraps_yaw() -> None:
    traj = time_parametrize(np.array([[0.0, 0.0, 3.0], [0.0, 0.0, -3.0]]), np.array([0.6, 0.6, 1.2]), 0.05, yaw_index=2)
    assert np.all(np.diff(traj[:, 2]) >= 0) and traj[-1, 2] == pytest.approx(2 * math.pi - 3.0)
    assert np.max(np.abs(np.diff(traj[:, 2]))) <= 0.01 and len(traj) < 60


@pytest.fixture(scope="module")
def r1() -> RobotSpec:
    return load_robot("r1")


@pytest.fixture(scope="module")
def apartment(r1: RobotSpec) -> CollisionWorld:
    return CollisionWorld(r1, load_scene(APARTMENT))


def test_base_across_apartment(r1: RobotSpec, apartment: CollisionWorld) -> None:
    q = r1.keyframe_q("canonical")
    base = r1.group_indices("base")
    is_valid = base_validity(apartment, q, base)
    start, goal = (0.0, 0.0, 0.0), (2.2, -2.5, math.pi / 2)  # south of the dining table, which blocks the line
    result = plan_base(is_valid, start, goal, ROOM_XY, max_checks=100_000, rng_seed=11)
    check_endpoints(result, start, goal, 2)
    assert result.reason == "rrtconnect"
    assert path_valid(lambda p: is_valid(*p), result.path, 0.01, 2)
    traj = time_parametrize(result.path, r1.velocity_limits()[base], 1 / 30, yaw_index=2)
    q_at = np.repeat(q[None], len(traj), axis=0)
    q_at[:, base] = traj
    assert not any(apartment.in_collision(qi) for qi in q_at[::5])
    again = plan_base(is_valid, start, goal, ROOM_XY, max_checks=100_000, rng_seed=11)
    np.testing.assert_array_equal(again.path, result.path)


def test_left_arm_to_dining_table(r1: RobotSpec, apartment: CollisionWorld) -> None:
    q = r1.keyframe_q("canonical", NEAR_TABLE_BASE)
    arm = r1.group_indices("left_arm")
    goal_q = q.copy()
    goal_q[arm] = LEFT_ARM_OVER_TABLE
    eef = Kinematics(r1).fk(goal_q, r1.arms["left"].eef_frame)[:3, 3]
    table = apartment.body("dining_table").T_world_body[:3, 3]
    assert abs(eef[0] - table[0]) < 0.6 and abs(eef[1] - table[1]) < 0.45 and 0.75 < eef[2] < 1.0
    is_valid = joint_validity(apartment, q, arm)
    lo, hi = r1.limits(r1.joint_groups["left_arm"])
    direct = plan_joints(is_valid, q[arm], LEFT_ARM_OVER_TABLE, lo, hi, rng_seed=5)
    assert direct.reason == "direct"
    planned = plan_joints(is_valid, q[arm], LEFT_ARM_OVER_TABLE, lo, hi, rng_seed=5, try_direct=False)
    check_endpoints(planned, q[arm], LEFT_ARM_OVER_TABLE)
    assert planned.reason == "rrtconnect" and path_valid(is_valid, planned.path, 0.01)
    again = plan_joints(is_valid, q[arm], LEFT_ARM_OVER_TABLE, lo, hi, rng_seed=5, try_direct=False)
    np.testing.assert_array_equal(again.path, planned.path)
    traj = time_parametrize(planned.path, r1.velocity_limits(r1.joint_groups["left_arm"]), 1 / 30)
    assert np.max(np.abs(np.diff(traj, axis=0))) <= 0.01
