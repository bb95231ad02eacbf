"""Tests of momagen.tamp.gaze on the real R1 model: the torso's gaze path within its limits and
clear of collisions, bearings along a path, aiming round at a target behind, tracking within
velocity limits, and the base turned to face the target where that stays collision free."""

from __future__ import annotations

import math

import numpy as np
import pytest

from momagen.tamp.gaze import (
    GazeConfig,
    aim_torso,
    bearings_along,
    clear_gaze_path,
    face_target_path,
    gaze_angles,
    gaze_torso_path,
    track_within_limits,
)


def test_gaze_torso_path_aims_the_eyes_within_limits(spec, kin):
    q0 = spec.keyframe_q("canonical")
    T = 120
    q_path = np.repeat(q0[None], T, axis=0)
    q_path[:, spec.group_indices("base")] = np.column_stack([np.linspace(0, 1.5, T), np.zeros(T), np.zeros(T)])
    point = np.array([2.0, 1.5, 0.8])  # ahead and to the left
    dt = 1 / 30
    cfg = GazeConfig()
    out = gaze_torso_path(kin, q_path, point, np.random.default_rng(0), dt, cfg)
    idx = spec.group_indices("torso")
    other = np.setdiff1d(np.arange(len(q0)), idx)
    np.testing.assert_array_equal(out[:, other], q_path[:, other])
    np.testing.assert_allclose(out[[0, -1]], q_path[[0, -1]])
    lo, hi = spec.limits(spec.joint_groups["torso"])
    assert np.all(out[:, idx] >= lo - 1e-12) and np.all(out[:, idx] <= hi + 1e-12)
    vmax = cfg.velocity_scale * spec.velocity_limits(spec.joint_groups["torso"]) * dt
    assert np.all(np.abs(np.diff(out[:, idx], axis=0)) <= vmax + 1e-9)
    before, after = gaze_angles(kin, q_path, point), gaze_angles(kin, out, point)
    assert after.mean() < 0.5 * before.mean()
    assert np.mean(after < math.radians(5)) > 0.3 and np.all(before > math.radians(30))
    # Where every re-aimed row would collide, the torso keeps the path's own.
    blocked = gaze_torso_path(kin, q_path, point, np.random.default_rng(0), dt, cfg, collides=lambda q: True)
    np.testing.assert_array_equal(blocked, q_path)


def _eyes_bearing(kin, q):
    """Bearing of the eyes' optical axis relative to the base heading (rad)."""
    spec = kin.spec
    axis = kin.fk(q, spec.cameras[spec.head_camera].frame)[:3, 0]
    return (math.atan2(axis[1], axis[0]) - q[spec.group_indices("base")[2]] + math.pi) % (2 * math.pi) - math.pi


def test_bearings_along_unwraps_from_the_arrival():
    # The base turns left on the spot by 170 deg towards a target that starts behind it to the right.
    T = 60
    q_path = np.zeros((T, 3))
    q_path[:, 2] = np.linspace(0.0, math.radians(170), T)
    point = np.array([math.cos(math.radians(175)), math.sin(math.radians(175))])
    rel = bearings_along(q_path, np.arange(3), point)
    assert rel[-1] == pytest.approx(math.radians(5))
    assert rel[0] == pytest.approx(math.radians(175))  # continuous from the end: on the left, not -185
    assert np.all(np.abs(np.diff(rel)) < 0.1)


def test_aim_torso_turns_the_eyes_towards_the_side_a_target_behind_comes_from(spec, kin):
    q = spec.keyframe_q("untucked")
    behind = np.array([-2.0, -0.2, 0.9])  # about 174 deg round, slightly to the right
    rng = np.random.default_rng(0)
    assert abs(_eyes_bearing(kin, q)) < math.radians(10)
    for side in (+1, -1):  # the base's turn will bring it round from the left (+), or the right (-)
        torso = aim_torso(kin, q, behind, side * math.radians(186 if side > 0 else 174), rng)
        q_aim = q.copy()
        q_aim[spec.group_indices("torso")] = torso
        assert side * _eyes_bearing(kin, q_aim) > math.radians(60)
        lo, hi = spec.limits(spec.joint_groups["torso"])
        assert np.all(torso >= lo) and np.all(torso <= hi)
    ahead = np.array([1.5, 1.0, 0.8])  # in reach of a look-at: aimed at exactly
    q_aim = q.copy()
    q_aim[spec.group_indices("torso")] = aim_torso(kin, q, ahead, math.atan2(1.0, 1.5), rng)
    assert gaze_angles(kin, q_aim[None], ahead)[0] < math.radians(1.0)


def test_track_within_limits_follows_the_goal_and_lands_on_the_end():
    T, step = 100, np.array([0.05])
    goal = np.full((T, 1), 2.0)
    out = track_within_limits(goal, np.array([0.0]), np.array([0.5]), step)
    assert out[0, 0] == 0.0 and out[-1, 0] == 0.5
    assert np.all(np.abs(np.diff(out[:, 0])) <= 0.05 + 1e-12)
    assert out[40, 0] == pytest.approx(2.0)  # reached the goal as fast as the limit allows (40 steps)
    assert out[38, 0] < 2.0
    assert out[69, 0] == pytest.approx(2.0)  # and left it only as late as reaching the end allows
    assert out[71, 0] < 2.0
    far = track_within_limits(goal, np.array([0.0]), np.array([10.0]), step)  # the end is out of reach
    assert far[-1, 0] == 10.0 and np.all(np.diff(far[:-1, 0]) == pytest.approx(0.05))


def test_clear_gaze_path_avoids_the_colliding_rows_and_keeps_the_rest():
    T, step = 200, np.array([0.05])
    plain = np.zeros((T, 2))
    gaze = plain.copy()
    gaze[1:-1, 1] = 1.0
    collides = lambda q: 90 <= q[0] <= 110 and q[1] > 0.5  # noqa: E731  an obstacle in the middle
    t = np.arange(T, dtype=float)
    plain[:, 0] = gaze[:, 0] = t  # column 0 is the time, to place the obstacle
    out = clear_gaze_path(gaze, plain, np.array([1]), collides, step)
    assert not any(collides(q) for q in out)
    assert np.all(np.abs(np.diff(out[:, 1])) <= 0.05 + 1e-12)
    np.testing.assert_array_equal(out[[0, -1]], plain[[0, -1]])
    assert np.all(out[30:60, 1] == 1.0) and np.all(out[140:170, 1] == 1.0)  # away from it, the gaze
    everywhere = clear_gaze_path(gaze, plain, np.array([1]), lambda q: q[1] > 0.01, step)
    np.testing.assert_array_equal(everywhere, plain)  # no clear gaze anywhere: the plain path


# ---------------------------------------------------------------------------------------------- heading while driving
def _bearing_offsets(path, point):
    bearing = np.arctan2(point[1] - path[:, 1], point[0] - path[:, 0])
    return (path[:, 2] - bearing + math.pi) % (2 * math.pi) - math.pi


def test_face_target_path_keeps_the_arrival_bearing_and_the_ends():
    path = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [3.0, 2.0, math.pi / 2]])
    point = np.array([3.5, 2.5])
    out = face_target_path(path, point, lambda x, y, yaw: True)
    np.testing.assert_allclose(out[0], path[0])
    np.testing.assert_allclose(out[-1, :2], path[-1, :2])
    assert (out[-1, 2] - path[-1, 2]) % (2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    offsets = _bearing_offsets(out[1:], point)
    np.testing.assert_allclose(offsets, offsets[-1], atol=1e-9)  # the goal's bearing all along
    assert np.all(np.linalg.norm(np.diff(out[:, :2], axis=0), axis=1) <= 0.05 + 1e-9)
    assert np.all(np.abs(np.diff(out[:, 2])) < math.pi)  # continuous headings


def test_face_target_path_keeps_planned_headings_where_turning_collides():
    path = np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0]])
    point = np.array([2.0, 3.0])

    def is_valid(x, y, yaw):  # a corridor from x = 1 to 2 where only the planned heading fits
        return not (1.0 <= x <= 2.0) or abs((yaw + math.pi) % (2 * math.pi) - math.pi) < 0.05

    out = face_target_path(path, point, is_valid)
    assert all(is_valid(*w) for w in out)
    inside = (out[:, 0] >= 1.0) & (out[:, 0] <= 2.0)
    np.testing.assert_allclose(out[inside, 2] % (2 * math.pi), 0.0, atol=1e-9)
    turned = out[(out[:, 0] > 2.2) & (out[:, 0] < 3.8)]
    np.testing.assert_allclose(_bearing_offsets(turned, point), _bearing_offsets(turned, point)[0], atol=1e-9)
