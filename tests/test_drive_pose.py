"""The driving pose gives way to the arrival pose at a goal where it collides (issue 4).

The compact pose for driving is a soft constraint (retraction), reaching the sampled base a hard
one. In pick_cup's room a shelf board 1.3 m up, 0.2 m in front of a goal 1 m ahead of the start,
is hit by the right hand in the source's carry pose of phase 0 but clears the crouched (canonical)
torso the plan arrives in. Planned in the carry pose, the goal is "in collision"; the drive instead
takes the arrival torso before leaving and reaches the goal without a colliding command.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from momagen.io.demos import load_demo
from momagen.planning import motion
from momagen.planning.kinematics import Kinematics
from momagen.sim_backends import make_backend
from momagen.tamp import source
from momagen.tamp.config import GenerationConfig
from momagen.tamp.generator import Attempt
from momagen.tamp.methods import get_method
from momagen.taskspec.task import load_task
from momagen.world.bodies import BodySpec, Shape
from momagen.world.geometry import T_from_xyyaw

GOAL = (1.0, 0.0, 0.0)


def _drive(method: str):
    task = load_task("pick_cup")
    T_board = T_from_xyyaw(GOAL[0] + 0.2, GOAL[1], 0.0)
    T_board[2, 3] = 1.3
    board = BodySpec("shelf_board", "box", (Shape("box", (0.1, 0.8, 0.05)),), T_board, category="obstacle")
    scene = replace(task.scene, bodies=task.scene.bodies + (board,))
    demo = load_demo(task.source_demo)
    with make_backend("pybullet", task.robot, task.backend_config(**GenerationConfig().backend_overrides())) as backend:
        attempt = Attempt(task, demo, source.segment_source(demo, task), scene, backend, Kinematics(task.robot),
                          get_method(method), GenerationConfig(), np.random.default_rng(0))
        attempt.start()
        q_carry = attempt.navigator.carry_q(0)
        q_carry[attempt.cmd.base_idx] = GOAL
        q_arrive = q_carry.copy()
        q_arrive[attempt.cmd.torso_idx] = task.robot.keyframe_q("canonical")[attempt.cmd.torso_idx]
        sent: list[np.ndarray] = []
        send_q = attempt.cmd.send_q
        attempt.cmd.send_q = lambda qs: (sent.extend(np.atleast_2d(qs)), send_q(qs))  # type: ignore[method-assign]
        ok = attempt.navigator.drive(0, GOAL, q_arrive, 0)
        yield attempt, q_carry, q_arrive, ok, np.array(sent), backend.joint_positions().copy()


@pytest.fixture(scope="module")
def drive():
    yield from _drive("momagen")


@pytest.fixture(scope="module")
def drive_without_gaze():
    """The same drive without the soft visibility, whose aiming of the eyes also turns the torso."""
    yield from _drive("momagen_no_soft_vis")


def test_the_carry_pose_collides_at_the_goal_and_the_arrival_pose_does_not(drive):
    attempt, q_carry, q_arrive, _, _, _ = drive
    assert attempt.cmd.world.in_collision(q_carry)
    assert not attempt.cmd.world.in_collision(q_arrive)
    result = motion.plan_base(motion.base_validity(attempt.cmd.world, q_carry, attempt.cmd.base_idx), (0.0, 0.0, 0.0), GOAL,
                              attempt.navigator.room_bounds())
    assert not result.success and result.reason == "goal in collision"


def test_the_drive_reaches_the_goal_in_the_arrival_torso(drive):
    attempt, _, q_arrive, ok, sent, q_end = drive
    assert ok
    assert np.allclose(q_end[attempt.cmd.base_idx], GOAL, atol=0.03)
    assert np.allclose(q_end[attempt.cmd.torso_idx], q_arrive[attempt.cmd.torso_idx], atol=0.03)
    nodes = [d for _, d in attempt.tree.graph.nodes(data=True) if d["kind"] == "drive_pose"]
    assert [d["outcome"] for d in nodes] == ["ok"]
    colliding = [t for t, q in enumerate(sent) if attempt.cmd.world.in_collision(q)]
    assert not colliding, f"{len(colliding)} of {len(sent)} commanded rows collide, first at row {colliding[0]}"


def test_the_torso_takes_the_driving_pose_in_one_move(drive_without_gaze):
    """The driving pose is chosen before the torso moves: the robot starts in the arrival torso, so
    it leaves with that torso and never turns to the carry pose's (which collides at the goal)."""
    attempt, q_carry, q_arrive, ok, sent, _ = drive_without_gaze
    assert ok
    base = sent[:, attempt.cmd.base_idx[:2]]
    leaves = int(np.argmax(np.linalg.norm(base - base[0], axis=1) > 1e-3))
    assert leaves > 0, "the base never moved"
    torso = sent[:leaves, attempt.cmd.torso_idx]
    assert np.abs(q_carry[attempt.cmd.torso_idx] - q_arrive[attempt.cmd.torso_idx]).max() > 0.1
    assert np.allclose(torso, q_arrive[attempt.cmd.torso_idx], atol=1e-6), "the torso moved before the base left"
