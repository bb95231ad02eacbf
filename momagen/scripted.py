"""Scripted motions turned into 21-D action sequences: joint ramps, base drives, gripper holds.

These are the building blocks of the scripted demo and of scripted source demonstrations. A
motion is planned as a list of full joint vectors at the control rate and converted to actions
with :meth:`RobotSpec.action_from_q`, so whatever executes it (a backend, a recorder) sees the
same absolute-target actions that a teleoperator would send. Durations come from the robot's
velocity limits, so every motion is feasible for the position controllers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from momagen.errors import MomagenError
from momagen.geometry import make_T, rpy_to_matrix
from momagen.kinematics import Kinematics
from momagen.robot import RobotSpec


@dataclass(frozen=True)
class Grippers:
    """Gripper commands in [-1, 1] (-1 open, +1 closed) for the left and right hands."""

    left: float = -1.0
    right: float = -1.0

    def as_tuple(self) -> tuple[float, float]:
        return (self.left, self.right)


def ramp_duration_s(spec: RobotSpec, q_from: np.ndarray, q_to: np.ndarray, speed: float = 0.6) -> float:
    """Time (s) to move from ``q_from`` to ``q_to`` with every joint at most ``speed`` x its limit."""
    dq = np.abs(q_to - q_from)
    return float(np.max(dq / (speed * spec.velocity_limits()))) if dq.size else 0.0


def joint_ramp(spec: RobotSpec, q_from: np.ndarray, q_to: np.ndarray, dt: float, speed: float = 0.6,
               min_steps: int = 1) -> np.ndarray:
    """Joint vectors (T x n) from ``q_from`` (excluded) to ``q_to`` (included), smooth in time.

    A cosine (minimum-jerk-like) time profile; the peak speed stays under ``speed * pi / 2`` of
    each joint's limit, which is below the limit for ``speed <= 0.6``.
    """
    steps = max(min_steps, int(math.ceil(ramp_duration_s(spec, q_from, q_to, speed) / dt)))
    s = 0.5 - 0.5 * np.cos(np.linspace(0.0, math.pi, steps + 1)[1:])
    return q_from + s[:, None] * (q_to - q_from)


def actions_for(spec: RobotSpec, qs: np.ndarray, grippers: Grippers) -> np.ndarray:
    """Actions (T x 21) that track the joint vectors ``qs`` with fixed gripper commands."""
    return np.stack([spec.action_from_q(q, grippers.as_tuple()) for q in qs])


def hold(spec: RobotSpec, q: np.ndarray, grippers: Grippers, steps: int) -> np.ndarray:
    """Actions that keep ``q`` for ``steps`` control steps (e.g. while a gripper closes)."""
    return actions_for(spec, np.repeat(q[None], steps, axis=0), grippers)


def T_world_side_grasp(center_world: np.ndarray, approach_yaw_rad: float, standoff_m: float = 0.0) -> np.ndarray:
    """A horizontal grasp: gripper +x along the approach heading, fingers closing horizontally.

    ``standoff_m`` moves the grasp back along the approach axis (a pregrasp pose).
    """
    R = rpy_to_matrix(0.0, 0.0, approach_yaw_rad)
    return make_T(np.asarray(center_world, float) - standoff_m * R[:, 0], R=R)


class IKFailed(MomagenError):
    """A scripted waypoint could not be reached (the script's scene is not what it expects)."""


def solve_or_raise(kin: Kinematics, side: str, T_world_target: np.ndarray, q_seed: np.ndarray,
                   rng: np.random.Generator, with_torso: bool = False) -> np.ndarray:
    """IK for one arm (optionally with the torso); raises :class:`IKFailed` with the reason."""
    solve = kin.solve_arm_torso if with_torso else kin.solve_arm
    result = solve(side, T_world_target, q_seed, rng)
    if not result.success:
        raise IKFailed(f"scripted waypoint for the {side} arm is unreachable: {result.reason}")
    return result.q
