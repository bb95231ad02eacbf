"""Scripted motions turned into 21-D action sequences: joint ramps, base drives, gripper holds.

These are the building blocks of the scripted demo and of scripted source demonstrations. A
motion is planned as a list of full joint vectors at the control rate and converted to actions
with :meth:`RobotSpec.action_from_q`, so whatever executes it (a backend, a recorder) sees the
same absolute-target actions that a teleoperator would send. Durations come from the robot's
velocity limits, so every motion is feasible for the position controllers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from momagen.errors import MomagenError
from momagen.planning.kinematics import Kinematics
from momagen.world.geometry import make_T, rpy_to_matrix
from momagen.world.robot import RobotSpec


@dataclass(frozen=True)
class Grippers:
    """Gripper commands in [-1, 1] (-1 open, +1 closed) for the left and right hands."""

    left: float = -1.0
    right: float = -1.0

    def as_tuple(self) -> tuple[float, float]:
        return (self.left, self.right)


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
