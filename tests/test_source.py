"""Tests of momagen.tamp.source on the real recorded source demos of pick_cup and tidy_table."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from momagen.errors import SpecError
from momagen.io.demos import T_from_pose7, load_demo
from momagen.tamp.source import (
    effective_reference,
    pregrasp_world,
    reference_pose,
    segment_source,
    subsample_contact,
    subsample_indices,
    transform_segment,
)
from momagen.taskspec.task import ROBOT_FRAME, Phase, load_task
from momagen.world.geometry import T_from_xyyaw, T_from_xyz_rpy, T_inv, rpy_to_matrix
from momagen.world.robot import SIDES


@pytest.fixture(scope="module")
def task():
    return load_task("pick_cup")


@pytest.fixture(scope="module")
def demo(task):
    return load_demo(task.source_demo)


@pytest.fixture(scope="module")
def segs(demo, task):
    return segment_source(demo, task)


def _eef_src(demo, side, step):
    j = SIDES.index(side)
    return T_from_pose7(demo.final.eef_pose[0, j] if step == demo.num_steps else demo.obs.eef_pose[step, j])


def test_segments_follow_the_annotation(task, demo, segs):
    assert len(segs) == len(task.phases) == 1
    ph, ann = segs[0], task.phases[0]
    assert (ph.index, ph.type, ph.start_step, ph.end_step) == (0, ann.type, 0, ann.end_step)
    assert ph.active_sides == ann.active_sides == ("left",) and ph.arms["right"] is None and not ph.coordinated
    seg, a = ph.arms["left"], ann.arms["left"]
    assert (seg.mp_end_step, seg.term_step, seg.object_ref, seg.attached_obj, seg.retract_type, seg.symmetric) == \
        (a.mp_end_step, a.subtask_term_step, "cup", None, "no_retract", False)
    K = a.subtask_term_step - a.mp_end_step + 1
    assert seg.num_poses == K and seg.T_ref_eef.shape == (K, 4, 4) and seg.gripper_cmd.shape == (K,)
    sl = task.robot.action_slices()["left_gripper"]
    steps = np.minimum(np.arange(a.mp_end_step, a.subtask_term_step + 1), demo.num_steps - 1)
    np.testing.assert_array_equal(seg.gripper_cmd, demo.actions[steps, sl].ravel())
    assert seg.gripper_cmd[0] == -1.0 and seg.gripper_cmd[-1] == 1.0  # opens at the pregrasp, closed while lifting


def test_contact_segment_starts_at_the_pregrasp_in_the_cup_frame(demo, segs):
    seg = segs[0].arms["left"]
    t = seg.mp_end_step
    T_world_cup = T_from_pose7(demo.obs.object_poses["cup"][t])
    np.testing.assert_allclose(seg.T_world_ref_src, T_world_cup, atol=1e-12)
    np.testing.assert_allclose(seg.T_ref_eef[0], T_inv(T_world_cup) @ _eef_src(demo, "left", t), atol=1e-12)
    np.testing.assert_allclose(seg.T_world_pregrasp_src, _eef_src(demo, "left", t), atol=1e-12)
    standoff = float(np.linalg.norm(seg.T_ref_pregrasp[:3, 3]))
    assert 0.05 < standoff < 0.25  # the operator stops 12 cm before the grasp


def test_round_trip_at_the_source_reference(demo, segs):
    seg = segs[0].arms["left"]
    targets = transform_segment(seg, seg.T_world_ref_src)
    src = np.stack([_eef_src(demo, "left", t) for t in range(seg.mp_end_step, seg.term_step + 1)])
    np.testing.assert_allclose(targets, src, atol=1e-9)
    np.testing.assert_allclose(pregrasp_world(seg, seg.T_world_ref_src), src[0], atol=1e-9)


def test_moved_object_carries_the_segment(segs):
    seg = segs[0].arms["left"]
    T_new = T_from_xyz_rpy((0.3, -0.2, 0.75), (0.0, 0.0, 0.4))
    targets = transform_segment(seg, T_new)
    np.testing.assert_allclose(T_inv(T_new) @ targets, seg.T_ref_eef, atol=1e-9)
    # equivalently T_obj_new . inv(T_obj_src) . T_eef_src
    np.testing.assert_allclose(targets[5], T_new @ T_inv(seg.T_world_ref_src) @ seg.T_world_ref_src @ seg.T_ref_eef[5],
                               atol=1e-9)


def test_symmetric_object_transfers_translation_only(segs):
    seg = replace(segs[0].arms["left"], symmetric=True)
    T_new = seg.T_world_ref_src @ T_from_xyz_rpy((0.1, -0.05, 0.0), (0.0, 0.0, 0.8))
    targets = transform_segment(seg, T_new)
    src = seg.T_world_ref_src @ seg.T_ref_eef
    shift = T_new[:3, 3] - seg.T_world_ref_src[:3, 3]
    np.testing.assert_allclose(targets[:, :3, :3], src[:, :3, :3], atol=1e-12)
    np.testing.assert_allclose(targets[:, :3, 3], src[:, :3, 3] + shift, atol=1e-12)
    # a free yaw turns the segment about the vertical through the new object origin
    yawed = transform_segment(seg, T_new, free_yaw_rad=0.5)
    Rz = rpy_to_matrix(0.0, 0.0, 0.5)
    np.testing.assert_allclose(yawed[:, :3, :3], Rz @ src[:, :3, :3], atol=1e-12)
    np.testing.assert_allclose(yawed[:, :3, 3] - T_new[:3, 3], (targets[:, :3, 3] - T_new[:3, 3]) @ Rz.T, atol=1e-12)
    assert np.allclose(effective_reference(segs[0].arms["left"], T_new), T_new)


def test_coordinated_robot_frame_follows_the_base(task, demo):
    a = task.phases[0].arms["left"]
    coordinated = replace(task, phases=(Phase("coordinated", {"left": replace(a, object_ref=ROBOT_FRAME), "right": None}),))
    ph = segment_source(demo, coordinated)[0]
    seg = ph.arms["left"]
    assert ph.coordinated
    T_base_src = T_from_xyyaw(*demo.obs.base_pose[a.mp_end_step])
    np.testing.assert_allclose(seg.T_world_ref_src, T_base_src, atol=1e-12)
    T_base_new = T_from_xyyaw(-1.0, 2.0, 2.5)
    targets = transform_segment(seg, reference_pose({}, seg, T_base_new))
    src = T_base_src @ seg.T_ref_eef
    np.testing.assert_allclose(T_inv(T_base_new) @ targets, T_inv(T_base_src) @ src, atol=1e-9)
    with pytest.raises(ValueError, match="T_world_base"):
        reference_pose({}, seg)


def test_reference_pose_from_a_mapping(segs):
    seg = segs[0].arms["left"]
    T = T_from_xyz_rpy((1.0, 2.0, 0.75))
    assert np.array_equal(reference_pose({"cup": T}, seg), T)
    with pytest.raises(KeyError, match="cup"):
        reference_pose({"plate": T}, seg)


def test_two_phases_and_a_static_reference():
    task = load_task("tidy_table")
    demo = load_demo(task.source_demo)
    p1, p2 = segment_source(demo, task)
    assert p2.start_step == p1.end_step == task.phases[0].end_step
    s1, s2 = p1.arms["left"], p2.arms["left"]
    assert (s1.object_ref, s1.retract_type, s2.object_ref, s2.attached_obj) == \
        ("teacup", "retract_to_canonical_pose_maintain_orn", "sink", "teacup")
    assert s2.start_step == p1.end_step
    np.testing.assert_allclose(s2.T_world_ref_src, demo.initial_object_poses()["sink"])  # static: not recorded
    np.testing.assert_allclose(s2.T_world_pregrasp_src, _eef_src(demo, "left", s2.mp_end_step), atol=1e-9)


def test_annotation_outside_the_demo_is_an_error(task, demo):
    a = task.phases[0].arms["left"]
    bad = replace(task, phases=(Phase("uncoordinated", {"left": replace(a, subtask_term_step=demo.num_steps + 5),
                                                        "right": None}),))
    with pytest.raises(SpecError, match="subtask_term_step"):
        segment_source(demo, bad)
    unknown = replace(task, phases=(Phase("uncoordinated", {"left": replace(a, object_ref="teapot"), "right": None}),))
    with pytest.raises(SpecError, match="teapot"):
        segment_source(demo, unknown)


@pytest.mark.parametrize("K, m", [(193, 5), (4, 5), (6, 5), (1, 5), (50, 1)])
def test_subsample(K, m):
    idx = subsample_indices(K, m)
    if K <= 1:
        assert idx.size == 0
        return
    assert idx.size == min(m, K - 1) and idx[-1] == K - 1 and idx[0] >= 1
    assert np.all(np.diff(idx) > 0)
    poses = np.repeat(np.eye(4)[None], K, axis=0)
    poses[:, 0, 3] = np.arange(K)
    np.testing.assert_array_equal(subsample_contact(poses, m)[:, 0, 3], idx)


def test_frames_are_rigid(segs):
    seg = segs[0].arms["left"]
    R = seg.T_ref_eef[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.repeat(np.eye(3)[None], len(R), axis=0), atol=1e-9)
    assert math.isclose(float(np.linalg.det(R[0])), 1.0, abs_tol=1e-9)
