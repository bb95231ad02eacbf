"""Tests of momagen.planning.kinematics on the real robot models: FK against pybullet, Jacobians by finite
differences, IK round trips (FK of random configurations within limits, random base poses),
look-at, reach, failure reasons and seeded determinism."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from momagen.errors import UnknownNameError
from momagen.planning.kinematics import IKOptions, IKResult, Kinematics
from momagen.world.geometry import T_from_xyyaw, pose_error, quat_to_matrix, rotation_angle
from momagen.world.robot import RobotSpec, available_robots, load_robot

POS_TOL_M = 1e-3
ROT_TOL_RAD = math.radians(1.0)


@pytest.fixture(scope="module", params=available_robots())
def robot(request: pytest.FixtureRequest) -> tuple[RobotSpec, Kinematics]:
    spec = load_robot(request.param)
    return spec, Kinematics(spec)


def random_base(rng: np.random.Generator) -> tuple[float, float, float]:
    return float(rng.uniform(-3.0, 3.0)), float(rng.uniform(-3.0, 3.0)), float(rng.uniform(-math.pi, math.pi))


def random_q(spec: RobotSpec, rng: np.random.Generator, groups: tuple[str, ...]) -> np.ndarray:
    """'untucked' with a random base pose and ``groups`` drawn uniformly within their limits."""
    q = spec.keyframe_q("untucked", random_base(rng))
    for g in groups:
        lo, hi = spec.limits(spec.joint_groups[g])
        q[spec.group_indices(g)] = rng.uniform(lo, hi)
    return q


def seed_like(spec: RobotSpec, q: np.ndarray) -> np.ndarray:
    return spec.keyframe_q("untucked", tuple(q[spec.group_indices("base")]))


def check_result(spec: RobotSpec, r: IKResult, q_seed: np.ndarray, moved: tuple[str, ...]) -> None:
    """Within limits, and only the ``moved`` joints differ from the seed (never the base)."""
    lo, hi = spec.limits()
    assert np.all(r.q >= lo - 1e-12) and np.all(r.q <= hi + 1e-12)
    fixed = [i for i, j in enumerate(spec.joint_names) if j not in moved]
    assert np.array_equal(r.q[fixed], q_seed[fixed])
    assert not set(spec.joint_groups["base"]) & set(moved)


# ---------------------------------------------------------------------------- FK and Jacobian
def test_fk_matches_pybullet(robot: tuple[RobotSpec, Kinematics]) -> None:
    spec, kin = robot
    client = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(spec.urdf_path), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE,
                          physicsClientId=client)
        infos = [p.getJointInfo(body, i, physicsClientId=client) for i in range(p.getNumJoints(body, client))]
        link_index = {info[12].decode(): info[0] for info in infos}
        joint_index = {info[1].decode(): info[0] for info in infos}
        root = p.getBodyInfo(body, physicsClientId=client)[0].decode()
        assert set(link_index) | {root} == set(spec.links)
        assert {spec.base_link, spec.cameras[spec.head_camera].frame} | {a.eef_frame for a in spec.arms.values()} \
            <= set(link_index)
        lo, hi = spec.limits()
        rng = np.random.default_rng(1)
        worst_pos, worst_rot = 0.0, 0.0
        for _ in range(100):
            q = rng.uniform(lo, hi)
            q[spec.group_indices("base")] = random_base(rng)
            for name, value in zip(spec.joint_names, q):
                p.resetJointState(body, joint_index[name], value, physicsClientId=client)
            T_world = kin.fk_many(q, spec.links)
            assert np.allclose(T_world[root], np.eye(4), atol=1e-12)
            states = p.getLinkStates(body, list(link_index.values()), computeForwardKinematics=True,
                                     physicsClientId=client)
            for link, state in zip(link_index, states):
                T_pb = np.eye(4)
                T_pb[:3, :3], T_pb[:3, 3] = quat_to_matrix(state[5]), state[4]
                dp, dr = pose_error(T_world[link], T_pb)
                worst_pos, worst_rot = max(worst_pos, dp), max(worst_rot, dr)
        assert worst_pos <= 1e-6, worst_pos
        assert worst_rot <= 1e-6, worst_rot
    finally:
        p.disconnect(client)


def test_fk_single_frame_equals_fk_many(robot: tuple[RobotSpec, Kinematics]) -> None:
    spec, kin = robot
    q = random_q(spec, np.random.default_rng(2), ("torso", "left_arm", "right_arm"))
    frames = kin.fk_many(q, spec.links)
    for link in spec.links:
        assert np.array_equal(kin.fk(q, link), frames[link])
    frames[spec.base_link][0, 0] = 42.0  # returned arrays are copies, not views of pinocchio buffers
    assert kin.fk(q, spec.base_link)[0, 0] != 42.0


def test_fk_base_link_is_base_pose(robot: tuple[RobotSpec, Kinematics]) -> None:
    spec, kin = robot
    q = spec.keyframe_q("canonical", (1.5, -0.7, 2.0))
    assert np.allclose(kin.fk(q, spec.base_link), T_from_xyyaw(1.5, -0.7, 2.0), atol=1e-12)


def test_jacobian_matches_finite_differences(robot: tuple[RobotSpec, Kinematics]) -> None:
    spec, kin = robot
    rng = np.random.default_rng(3)
    frames = [a.eef_frame for a in spec.arms.values()] + [spec.cameras[spec.head_camera].frame]
    joints = spec.joint_names
    h = 1e-6
    for _ in range(5):
        q = random_q(spec, rng, ("torso", "left_arm", "right_arm"))
        for frame in frames:
            J = kin.jacobian(q, frame, joints)
            assert J.shape == (6, len(joints))
            J_fd = np.zeros_like(J)
            for i in range(len(joints)):
                dq = np.zeros(len(joints))
                dq[i] = h
                T_plus, T_minus = kin.fk(q + dq, frame), kin.fk(q - dq, frame)
                J_fd[:3, i] = (T_plus[:3, 3] - T_minus[:3, 3]) / (2 * h)
                dR = T_plus[:3, :3] @ T_minus[:3, :3].T  # world-frame rotation over 2h
                J_fd[3:, i] = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / (4 * h)
            assert np.abs(J - J_fd).max() < 1e-6
    arm = spec.arms["left"].joints
    J_arm = kin.jacobian(q, frames[0], arm)
    assert np.array_equal(J_arm, kin.jacobian(q, frames[0], joints)[:, list(spec.group_indices("left_arm"))])


def test_bad_inputs_are_reported(robot: tuple[RobotSpec, Kinematics]) -> None:
    spec, kin = robot
    q = spec.keyframe_q("untucked")
    with pytest.raises(UnknownNameError, match="frame"):
        kin.fk(q, "no_such_link")
    with pytest.raises(UnknownNameError, match="joint"):
        kin.jacobian(q, spec.base_link, ["no_such_joint"])
    with pytest.raises(UnknownNameError, match="arm side"):
        kin.solve_arm("middle", np.eye(4), q, np.random.default_rng(0))
    with pytest.raises(ValueError, match="shape"):
        kin.fk(q[:-1], spec.base_link)


# ---------------------------------------------------------------------------- IK
@pytest.mark.parametrize("side", ["left", "right"])
def test_arm_ik_round_trip(robot: tuple[RobotSpec, Kinematics], side: str) -> None:
    spec, kin = robot
    rng = np.random.default_rng(10)
    arm = spec.arms[side]
    n, ok = 1000, 0
    for _ in range(n):
        q_true = random_q(spec, rng, (f"{side}_arm",))
        T_target = kin.fk(q_true, arm.eef_frame)
        q_seed = seed_like(spec, q_true)
        r = kin.solve_arm(side, T_target, q_seed, rng)
        check_result(spec, r, q_seed, arm.joints)
        dp, dr = pose_error(kin.fk(r.q, arm.eef_frame), T_target)
        assert abs(dp - r.pos_err_m) < 1e-9 and abs(dr - r.rot_err_rad) < 1e-6
        if r.success:
            ok += 1
            assert dp <= POS_TOL_M and dr <= ROT_TOL_RAD and r.reason == "converged"
        else:
            assert "residual" in r.reason and "mm" in r.reason
    assert ok / n >= 0.99, ok / n


def test_arm_torso_ik_round_trip(robot: tuple[RobotSpec, Kinematics]) -> None:
    spec, kin = robot
    rng = np.random.default_rng(11)
    n, ok = 300, 0
    for i in range(n):
        side = ("left", "right")[i % 2]
        arm = spec.arms[side]
        q_true = random_q(spec, rng, ("torso", f"{side}_arm"))
        T_target = kin.fk(q_true, arm.eef_frame)
        q_seed = seed_like(spec, q_true)
        r = kin.solve_arm_torso(side, T_target, q_seed, rng)
        check_result(spec, r, q_seed, spec.joint_groups["torso"] + arm.joints)
        dp, dr = pose_error(kin.fk(r.q, arm.eef_frame), T_target)
        ok += r.success and dp <= POS_TOL_M and dr <= ROT_TOL_RAD
    assert ok / n >= 0.99, ok / n


def test_bimanual_ik_round_trip(robot: tuple[RobotSpec, Kinematics]) -> None:
    spec, kin = robot
    rng = np.random.default_rng(12)
    left, right = spec.arms["left"], spec.arms["right"]
    n, ok = 100, 0
    for _ in range(n):
        q_true = random_q(spec, rng, ("torso", "left_arm", "right_arm"))
        T_left, T_right = kin.fk(q_true, left.eef_frame), kin.fk(q_true, right.eef_frame)
        q_seed = seed_like(spec, q_true)
        r = kin.solve_bimanual(T_left, T_right, q_seed, rng)
        check_result(spec, r, q_seed, spec.joint_groups["torso"] + left.joints + right.joints)
        errors = [pose_error(kin.fk(r.q, left.eef_frame), T_left), pose_error(kin.fk(r.q, right.eef_frame), T_right)]
        assert abs(max(e[0] for e in errors) - r.pos_err_m) < 1e-9
        ok += r.success and all(dp <= POS_TOL_M and dr <= ROT_TOL_RAD for dp, dr in errors)
    assert ok / n >= 0.95, ok / n


def look_angle_and_roll(spec: RobotSpec, kin: Kinematics, q: np.ndarray,
                        point_world: np.ndarray) -> tuple[float, float]:
    """Angle (rad) between the head camera's +x axis and the point; roll (rad) of its y axis."""
    T = kin.fk(q, spec.cameras[spec.head_camera].frame)
    d = point_world - T[:3, 3]
    angle = math.acos(float(np.clip(T[:3, 0] @ d / np.linalg.norm(d), -1.0, 1.0)))
    return angle, math.asin(float(np.clip(T[2, 1], -1.0, 1.0)))


def point_in_front(spec: RobotSpec, kin: Kinematics, q: np.ndarray, distance_m: float, heading_rad: float,
                   height_m: float) -> np.ndarray:
    T_world_base = kin.fk(q, spec.base_link)
    p_base = np.array([distance_m * math.cos(heading_rad), distance_m * math.sin(heading_rad), height_m])
    return T_world_base[:3, :3] @ p_base + T_world_base[:3, 3]


def test_look_at(robot: tuple[RobotSpec, Kinematics]) -> None:
    spec, kin = robot
    rng = np.random.default_rng(13)
    n, ok, rolls = 200, 0, []
    for _ in range(n):
        q_seed = spec.keyframe_q("untucked", random_base(rng))
        point = point_in_front(spec, kin, q_seed, rng.uniform(0.6, 3.0), rng.uniform(-0.7, 0.7), rng.uniform(0.0, 1.8))
        r = kin.solve_look_at(point, q_seed, rng)
        check_result(spec, r, q_seed, spec.joint_groups["torso"])
        angle, roll = look_angle_and_roll(spec, kin, r.q, point)
        assert abs(angle - r.rot_err_rad) < 1e-6
        ok += r.success and angle <= ROT_TOL_RAD
        rolls.append(abs(roll))
    assert ok / n >= 0.99, ok / n
    assert np.median(rolls) < math.radians(5.0), np.degrees(np.median(rolls))
    # Straight ahead the camera can be level, and the roll penalty must find that.
    for height in (0.2, 1.0, 1.6):
        q_seed = spec.keyframe_q("untucked", random_base(rng))
        point = point_in_front(spec, kin, q_seed, 1.5, 0.0, height)
        r = kin.solve_look_at(point, q_seed, rng)
        angle, roll = look_angle_and_roll(spec, kin, r.q, point)
        assert r.success and angle <= ROT_TOL_RAD and abs(roll) < math.radians(1.0)


def test_look_at_holding_arm_poses(robot: tuple[RobotSpec, Kinematics]) -> None:
    spec, kin = robot
    rng = np.random.default_rng(14)
    n, ok = 30, 0
    for _ in range(n):
        q_seed = random_q(spec, rng, ())
        hold = {side: kin.fk(q_seed, arm.eef_frame) for side, arm in spec.arms.items()}
        point = point_in_front(spec, kin, q_seed, rng.uniform(0.8, 2.5), rng.uniform(-0.4, 0.4), rng.uniform(0.3, 1.2))
        r = kin.solve_look_at(point, q_seed, rng, hold=hold)
        moved = spec.joint_groups["torso"] + tuple(j for a in spec.arms.values() for j in a.joints)
        check_result(spec, r, q_seed, moved)
        angle, _ = look_angle_and_roll(spec, kin, r.q, point)
        held = [pose_error(kin.fk(r.q, spec.arms[s].eef_frame), T) for s, T in hold.items()]
        ok += r.success and angle <= ROT_TOL_RAD and all(dp <= POS_TOL_M and dr <= ROT_TOL_RAD for dp, dr in held)
    assert ok / n >= 0.9, ok / n


def test_unreachable_target_fails_with_reason(robot: tuple[RobotSpec, Kinematics]) -> None:
    spec, kin = robot
    q_seed = spec.keyframe_q("untucked", (0.5, 0.5, 0.3))
    T_target = kin.fk(q_seed, spec.arms["left"].eef_frame)
    T_target[:3, 3] += [3.0, 0.0, 0.0]
    for solve in (kin.solve_arm, kin.solve_arm_torso):
        r = solve("left", T_target, q_seed, np.random.default_rng(0))
        assert not r.success
        assert "reach" in r.reason and "residual" in r.reason and "mm" in r.reason
        assert r.pos_err_m > 1.5
        check_result(spec, r, q_seed, tuple(j for j in spec.joint_names if j not in spec.joint_groups["base"]))
    assert not kin.reach_check("left", kin.fk(q_seed, spec.base_link), T_target[:3, 3])


def test_reach_bounds_every_reachable_point(robot: tuple[RobotSpec, Kinematics]) -> None:
    spec, kin = robot
    rng = np.random.default_rng(15)
    torso = spec.group_indices("torso")
    for side, arm in spec.arms.items():
        reach = kin.arm_reach_m[side]
        assert 0.2 < reach < 3.0
        margins = []
        for _ in range(300):
            q = random_q(spec, rng, ("torso", f"{side}_arm"))
            T_world_base = kin.fk(q, spec.base_link)
            margins.append(kin.reach_margin(side, T_world_base, kin.fk(q, arm.eef_frame)[:3, 3], q[torso]))
        assert min(margins) >= -1e-9  # an upper bound: never rejects a reachable point
        assert min(margins) < 0.1 * reach  # and not a loose one
        T_world_base = T_from_xyyaw(1.0, 2.0, 0.5)
        q_default = spec.keyframe_q("untucked", (1.0, 2.0, 0.5))
        assert kin.reach_check(side, T_world_base, kin.fk(q_default, arm.eef_frame)[:3, 3])


def test_ik_is_deterministic_given_the_seed(robot: tuple[RobotSpec, Kinematics]) -> None:
    spec, kin = robot
    rng = np.random.default_rng(16)
    checked, with_restarts = 0, 0
    while with_restarts < 3 and checked < 300:
        q_true = random_q(spec, rng, ("right_arm",))
        q_seed = seed_like(spec, q_true)
        T_target = kin.fk(q_true, spec.arms["right"].eef_frame)
        a = kin.solve_arm("right", T_target, q_seed, np.random.default_rng(7))
        b = kin.solve_arm("right", T_target, q_seed, np.random.default_rng(7))
        assert np.array_equal(a.q, b.q) and a.iterations == b.iterations and a.restarts == b.restarts
        checked += 1
        with_restarts += a.restarts > 0
    assert with_restarts == 3  # the check above also covered the random restarts


def test_tolerances_are_respected(robot: tuple[RobotSpec, Kinematics]) -> None:
    spec, kin = robot
    rng = np.random.default_rng(17)
    tight = IKOptions(pos_tol_m=1e-6, rot_tol_rad=1e-6)
    for _ in range(20):
        q_true = random_q(spec, rng, ("left_arm",))
        T_target = kin.fk(q_true, spec.arms["left"].eef_frame)
        r = kin.solve_arm("left", T_target, seed_like(spec, q_true), rng, tight)
        if r.success:
            dp, dr = pose_error(kin.fk(r.q, spec.arms["left"].eef_frame), T_target)
            assert dp <= 1e-6 and dr <= 1e-6
    r = kin.solve_arm("left", T_target, q_true, rng)
    assert r.success and r.iterations == 1 and r.restarts == 0  # already there: no work
    assert rotation_angle(kin.fk(r.q, spec.arms["left"].eef_frame)[:3, :3].T @ T_target[:3, :3]) <= ROT_TOL_RAD
