"""Operator script of pick_cup: drive to the dining table looking at the cup, grasp it from the
side with the left hand and lift it."""

from __future__ import annotations

import numpy as np

from momagen.authoring.operator import Operator, OperatorError
from momagen.authoring.scripted import T_world_side_grasp
from momagen.taskspec.task import TaskSpec

SIDE = "left"


def stand_pose(op: Operator, center: np.ndarray, approach_yaw: float, lateral: float) -> tuple[np.ndarray, float]:
    """A base pose facing ``approach_yaw`` from which the arm reaches the pregrasp and the grasp."""
    R = np.array([[np.cos(approach_yaw), -np.sin(approach_yaw)], [np.sin(approach_yaw), np.cos(approach_yaw)]])
    for standoff in (0.58, 0.62, 0.54, 0.66):
        xy = center[:2] - R @ np.array([standoff, lateral])
        q = op.spec.keyframe_q("untucked", (xy[0], xy[1], approach_yaw))
        try:
            q_pre = op.solve(SIDE, T_world_side_grasp(center, approach_yaw, 0.12), with_torso=True, q_seed=q)
            op.solve(SIDE, T_world_side_grasp(center, approach_yaw), q_seed=q_pre, check_collision=False)
        except OperatorError:
            continue
        return q_pre, standoff
    raise OperatorError("no standing pose in front of the cup reaches it")


def record(op: Operator, task: TaskSpec) -> list[dict[str, tuple[int, int]]]:
    cup = task.scene.body("cup")
    center = cup.T_world_body[:3, 3] + np.array([0.0, 0.0, 0.45 * cup.params["height"]])
    yaw = 0.0  # the table's near (west) edge faces the robot's start
    q_pre, _ = stand_pose(op, center, yaw, lateral=0.2)
    op.pause(0.6)
    op.drive(*q_pre[:3], look_at=center)
    op.retract("untucked", sides=(SIDE,), torso=False)
    op.reach(SIDE, T_world_side_grasp(center, yaw, 0.12), with_torso=True)
    op.pause()
    mp_end = op.steps
    op.line(SIDE, T_world_side_grasp(center, yaw), speed_mps=0.05)
    op.gripper(SIDE, 1.0, 1.0)
    lift = T_world_side_grasp(center + np.array([0.0, 0.0, 0.13]), yaw)
    op.line(SIDE, lift, speed_mps=0.06)
    op.pause(0.8)
    return [{SIDE: (mp_end, op.steps)}]
