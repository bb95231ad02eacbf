"""Tests of momagen.tamp.contact in PyBullet: pick_cup's real source contact replayed on a moved cup,
bimanual tracking, the four retraction types and the held-object check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from momagen.errors import UnknownNameError
from momagen.io.demos import StepRecorder, load_demo
from momagen.io.replay import backend_config_for
from momagen.planning.collision import CollisionWorld
from momagen.planning.kinematics import Kinematics
from momagen.planning.motion import joint_ramp
from momagen.sim_backends import make_backend
from momagen.tamp.contact import (
    EXECUTION_FAILURE,
    ContactTracker,
    held_objects_ok,
    q_from_action,
    retract,
    track_contact,
)
from momagen.tamp.source import pregrasp_world, reference_pose, segment_source, transform_segment
from momagen.taskspec.predicates import make_checker
from momagen.taskspec.task import ArmSubtask, Phase, load_task
from momagen.world.assets import build_body
from momagen.world.geometry import make_T, pose_error


@pytest.fixture(scope="module")
def task():
    return load_task("pick_cup")


@pytest.fixture(scope="module")
def demo(task):
    return load_demo(task.source_demo)


@pytest.fixture(scope="module")
def kin(task):
    return Kinematics(task.robot)


@pytest.fixture(scope="module")
def seg(demo, task):
    return segment_source(demo, task)[0].arms["left"]


@pytest.fixture()
def backend(task, demo):
    with make_backend("pybullet", task.robot, backend_config_for(demo)) as b:
        b.load_scene(task.scene)
        yield b


def _phase(left_attached):
    return Phase("uncoordinated", {"left": ArmSubtask("cup", left_attached, 0, 1, "no_retract", False), "right": None})


@pytest.mark.parametrize("shift_xy", [(0.0, 0.0), (0.0, 0.05), (-0.05, 0.0)])
def test_source_contact_lifts_a_moved_cup(backend, task, demo, kin, seg, shift_xy):
    spec = task.robot
    T_cup = backend.object_pose("cup")
    T_cup[:2, 3] += shift_xy
    backend.set_object_pose("cup", T_cup)  # a D0-like shift, right after load_scene
    checker = make_checker(task)
    checker.reset(backend)
    rec = StepRecorder(backend)
    assert held_objects_ok(backend, _phase(None))[0]
    for a in demo.actions[:seg.mp_end_step]:  # open loop: the source's free-space part
        rec.record(a)
    q = q_from_action(spec, demo.actions[seg.mp_end_step - 1], backend.joint_positions())
    T_pre = pregrasp_world(seg, reference_pose(backend, seg))
    if any(shift_xy):  # reach the moved pregrasp
        ik = kin.solve_arm("left", T_pre, q, np.random.default_rng(0))
        assert ik.success, ik.reason
        for qq in joint_ramp(spec, q, ik.q, backend.control_dt):
            rec.record(spec.action_from_q(qq, (-1.0, -1.0)))
        q = ik.q
    assert pose_error(kin.fk(q, "left_eef_link"), T_pre)[0] < 2e-3
    before = len(rec)
    targets = transform_segment(seg, reference_pose(backend, seg))
    res = track_contact(backend, kin, spec, q, {"left": targets}, {"left": seg.gripper_cmd}, rec.record)
    assert res.success, res.reason
    assert res.steps == seg.num_poses - 1 == len(rec) - before  # every simulated step went through send
    assert res.max_pos_err_m < 5e-3 and res.max_rot_err_rad < math.radians(2.0)
    assert res.max_sim_pos_err_m < 1e-2
    assert res.gripper_final["left"] == 1.0 and res.failure == ""
    checker.update(backend)
    assert checker.success(), checker.reason()
    assert backend.object_pose("cup")[2, 3] - T_cup[2, 3] >= 0.10
    assert held_objects_ok(backend, _phase("cup")) == (True, "held objects as annotated")
    ok, reason = held_objects_ok(backend, _phase(None))
    assert not ok and "holds 'cup'" in reason


def test_bimanual_tracking_and_idle_parts_hold(backend, task, kin):
    spec = task.robot
    q = spec.keyframe_q("untucked")
    backend.set_robot_q(q)
    n = 91
    s = np.linspace(0.0, 2.0 * math.pi, n)
    targets = {}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        P = np.repeat(kin.fk(q, spec.arms[side].eef_frame)[None], n, axis=0)
        P[:, 1, 3] += sign * 0.05 * np.sin(s)  # a 10 cm circle in 3 s, mirrored between the arms
        P[:, 2, 3] += 0.05 * (1.0 - np.cos(s))
        targets[side] = P
    sent = []

    def send(action):
        sent.append(action)
        backend.step(action)

    res = track_contact(backend, kin, spec, q, targets, {"left": np.ones(n)}, send, hold_grippers={"left": -1, "right": -1})
    assert res.success, res.reason
    assert res.max_pos_err_m < 5e-3 and res.max_sim_pos_err_m < 5e-3
    acts = np.array(sent)
    sl = spec.action_slices()
    assert np.all(acts[:, sl["torso"]] == q[spec.group_indices("torso")])
    assert np.all(acts[:, sl["base"]] == q[spec.group_indices("base")])
    assert np.all(acts[:, sl["left_gripper"]] == 1.0) and np.all(acts[:, sl["right_gripper"]] == -1.0)
    for side in ("left", "right"):
        assert np.ptp(acts[:, sl[f"{side}_arm"]], axis=0).max() > 0.05  # both arms moved in the same steps
        assert pose_error(kin.fk(res.q_cmd_final, spec.arms[side].eef_frame), targets[side][-1])[0] < 1e-3

    # one arm only: the other keeps its joints and its gripper command
    sent.clear()
    q = res.q_cmd_final
    res = track_contact(backend, kin, spec, q, {"left": targets["left"][::-1]}, {}, send, hold_grippers={"left": 1, "right": -1})
    assert res.success
    acts = np.array(sent)
    assert np.all(acts[:, sl["right_arm"]] == q[spec.group_indices("right_arm")])
    assert np.all(acts[:, sl["right_gripper"]] == -1.0) and np.all(acts[:, sl["left_gripper"]] == 1.0)


def test_unreachable_contact_is_an_execution_failure(backend, task, kin):
    spec = task.robot
    q = spec.keyframe_q("untucked")
    backend.set_robot_q(q)
    T = kin.fk(q, "left_eef_link")
    targets = np.repeat(T[None], 30, axis=0)
    targets[:, 0, 3] += np.linspace(0.0, 1.5, 30)  # 1.5 m forward: beyond the arm's reach
    res = track_contact(backend, kin, spec, q, {"left": targets}, {}, backend.step)
    assert not res.success and res.failure == EXECUTION_FAILURE
    assert "cannot follow" in res.reason and 0 < res.steps < 29


def test_tracker_step_is_pure_and_within_velocity_limits(task, kin):
    spec = task.robot
    q = spec.keyframe_q("untucked")
    tracker = ContactTracker(kin, 1 / 30)
    T = kin.fk(q, "left_eef_link")
    T[0, 3] += 0.2  # far: the step is limited by the joint speeds
    q1, err = tracker.step(q, {"left": T})
    arm = spec.group_indices("left_arm")
    limit = 0.9 * spec.velocity_limits()[arm] / 30
    assert np.all(np.abs(q1[arm] - q[arm]) <= limit + 1e-12)
    assert np.array_equal(np.delete(q1, arm), np.delete(q, arm))
    assert 0.0 < err["left"][0] < 0.2


def _start_q(spec):
    q = spec.keyframe_q("untucked")
    q[spec.group_indices("left_arm")[3]] -= 0.3  # forearm rolled: an orientation the canonical pose does not have
    return q


@pytest.mark.parametrize("retract_type", ["no_retract", "retract_to_canonical_pose", "retract_to_canonical_pose_maintain_orn",
                                          "retract_to_start_of_arm_mp"])
def test_retraction_types(backend, task, kin, retract_type):
    spec = task.robot
    q = _start_q(spec)
    backend.set_robot_q(q)
    world = CollisionWorld(spec, task.scene)
    q_mp_start = spec.keyframe_q("canonical")
    q_mp_start[spec.group_indices("left_arm")] = [1.0, 0.1, -1.8, 0.0, 0.8, 0.0]
    sent = []

    def send(action):
        sent.append(action)
        backend.step(action)

    res = retract(backend, kin, spec, q, retract_type, "left", q_mp_start, send, world=world)
    assert res.success, res.reason
    assert res.steps == len(sent)
    canon = spec.keyframe_q("canonical")
    torso, left, right = (spec.group_indices(g) for g in ("torso", "left_arm", "right_arm"))
    qf = res.q_cmd_final
    assert np.array_equal(qf[right], q[right]) and np.array_equal(qf[:3], q[:3])
    if retract_type == "no_retract":
        assert res.steps == 0 and res.mode == "none" and np.array_equal(qf, q)
        return
    assert res.mode == "full" and res.steps > 10
    if retract_type == "retract_to_canonical_pose":
        np.testing.assert_allclose(qf[torso], canon[torso])
        np.testing.assert_allclose(qf[left], canon[left])
    elif retract_type == "retract_to_start_of_arm_mp":
        np.testing.assert_allclose(qf[torso], q[torso])
        np.testing.assert_allclose(qf[left], q_mp_start[left])
    else:
        np.testing.assert_allclose(qf[torso], canon[torso])
        T_start = kin.fk(q, "left_eef_link")
        q_canon = q.copy()
        q_canon[torso], q_canon[left] = canon[torso], canon[left]
        assert pose_error(kin.fk(qf, "left_eef_link"), kin.fk(q_canon, "left_eef_link"))[0] < 5e-3
        assert pose_error(T_start, kin.fk(q_canon, "left_eef_link"))[1] > math.radians(10)  # a real constraint
        worst = max(pose_error(kin.fk(q_from_action(spec, a, q), "left_eef_link"), T_start)[1] for a in sent)
        assert worst < math.radians(2.0)  # kept all the way, not only at the end
        assert pose_error(backend.link_pose("left_eef_link"), T_start)[1] < math.radians(3.0)
    actual = backend.joint_positions()
    assert np.max(np.abs(actual[3:13] - qf[3:13])) < 0.02  # the ramp ends where the robot is
    assert not world.in_collision(qf)


def test_retraction_falls_back_to_the_torso(backend, task, kin):
    spec = task.robot
    q = spec.keyframe_q("untucked")
    backend.set_robot_q(q)
    world = CollisionWorld(spec, task.scene)
    q_bad = q.copy()
    q_bad[spec.group_indices("left_arm")[1]] = -1.2  # upper arm swung into the chest
    assert world.in_collision(q_bad) and not world.in_collision(q)
    sent = []
    res = retract(backend, kin, spec, q, "retract_to_start_of_arm_mp", "left", q_bad, sent.append, world=world)
    assert not res.success and res.mode == "torso_only" and "torso_link" in res.reason
    torso_only = q.copy()
    torso_only[3:7] = spec.keyframe_q("canonical")[3:7]
    np.testing.assert_allclose(res.q_cmd_final, torso_only)
    assert len(sent) == res.steps > 0
    # the arm configuration of the start of the motion is missing: torso only again, never an exception
    res = retract(backend, kin, spec, q, "retract_to_start_of_arm_mp", "left", None, sent.append)
    assert not res.success and res.mode == "torso_only" and "start of the arm motion" in res.reason
    # an obstacle in the way of both: nothing moves
    canon = spec.keyframe_q("canonical")
    full = joint_ramp(spec, q, np.concatenate([q[:3], canon[3:13], q[13:]]), backend.control_dt)
    p = kin.fk(full[9], "left_eef_link")[:3, 3] - [0.0, 0.0, 0.03]
    world.add_body(build_body("blocker", "box", make_T(p), {"size": [0.06, 0.06, 0.06]}))
    assert not world.in_collision(q)
    sent.clear()
    res = retract(backend, kin, spec, q, "retract_to_canonical_pose", "left", None, sent.append, world=world)
    assert not res.success and res.mode == "none" and res.steps == 0 == len(sent) and "blocker" in res.reason
    assert np.array_equal(res.q_cmd_final, q)
    with pytest.raises(UnknownNameError, match="retract_to_canonical_pose"):
        retract(backend, kin, spec, q, "tuck", "left", None, backend.step)


def test_held_objects_mismatch(backend):
    ok, reason = held_objects_ok(backend, _phase("cup"))
    assert not ok and reason == "the left gripper holds nothing, expected 'cup'"
    idle = Phase("uncoordinated", {"left": None, "right": ArmSubtask("cup", None, 0, 1, "no_retract", False)})
    assert held_objects_ok(backend, idle)[0]
    # An idle arm that should be carrying the cup to a later phase (which places it) is checked too.
    ok, reason = held_objects_ok(backend, idle, [idle, _phase("cup")])
    assert not ok and reason == "the idle left gripper holds nothing, expected 'cup' (carried to a later phase)"
    assert held_objects_ok(backend, idle, [_phase(None)])[0]
