"""A scripted teleoperator: drives, pauses, corrects and manipulates like a person at a teleop interface.

No human operator is available to record the source demos, so :class:`Operator` stands in for one.
It is deliberately *not* a planner: it drives in legs with hesitations between them, weaves a little
off the straight line, overshoots its stopping point and corrects back, pauses before contact, and
moves at varying speeds. Every motion is sent to the backend as the same absolute-target 21-D
actions a keyboard teleop would send (:mod:`tools/teleop.py`), through a recorder that stores them.

Waypoints are solved with :class:`~momagen.planning.kinematics.Kinematics` and, when a
:class:`~momagen.planning.collision.CollisionWorld` is given, re-solved from other random seeds until the
arm configuration is collision-free (the operator "sees" the furniture).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from momagen.errors import MomagenError
from momagen.planning.kinematics import Kinematics
from momagen.planning.motion import joint_ramp
from momagen.world.geometry import matrix_to_quat, quat_to_matrix, wrap_angle


class OperatorError(MomagenError):
    """The scripted operator cannot do what its script asks in this scene."""


@dataclass(frozen=True)
class Style:
    """How human the operator is. Speeds are fractions of the joint velocity limits."""

    drive_speed: tuple[float, float] = (0.45, 0.65)
    arm_speed: tuple[float, float] = (0.3, 0.5)
    contact_speed: float = 0.15
    hesitation_s: tuple[float, float] = (0.3, 0.9)
    weave_m: float = 0.02  # lateral wobble amplitude while driving
    overshoot_m: tuple[float, float] = (0.03, 0.06)
    joint_noise_rad: float = 0.01  # small error on arm waypoints before contact


class Operator:
    """Sends actions through ``send(action)`` (a recorder's ``record`` or ``backend.step``).

    ``q`` is the commanded configuration (the last target sent), which is what a teleop
    interface knows; ``grippers`` the commanded (left, right) gripper values in [-1, 1].
    """

    def __init__(self, backend, kin: Kinematics, rng: np.random.Generator, send: Callable[[np.ndarray], None],
                 collision_world=None, style: Style = Style(), on_step: Callable[[], None] | None = None) -> None:
        self.backend, self.kin, self.rng, self._send = backend, kin, rng, send
        self.spec = kin.spec
        self.world = collision_world
        self.style = style
        self.on_step = on_step
        self.q = backend.joint_positions().copy()
        self.grippers = [-1.0, -1.0]
        self.steps = 0
        self.dt = backend.control_dt
        self._base = self.spec.group_indices("base")

    # ------------------------------------------------------------------ primitives
    def send_q(self, qs: np.ndarray) -> None:
        for q in np.atleast_2d(qs):
            self.q = np.array(q, dtype=float)
            self._send(self.spec.action_from_q(self.q, (self.grippers[0], self.grippers[1])))
            self.steps += 1
            if self.on_step:
                self.on_step()

    def pause(self, seconds: float | None = None) -> None:
        s = seconds if seconds is not None else self.rng.uniform(*self.style.hesitation_s)
        self.send_q(np.repeat(self.q[None], max(1, int(round(s / self.dt))), axis=0))

    def gripper(self, side: str, command: float, seconds: float = 0.8) -> None:
        self.grippers[0 if side == "left" else 1] = float(command)
        self.pause(seconds)

    def move_q(self, q_target: np.ndarray, speed: float | None = None) -> None:
        speed = speed if speed is not None else self.rng.uniform(*self.style.arm_speed)
        q_target = np.array(q_target, dtype=float)
        q_target[self._base[2]] = self.q[self._base[2]] + wrap_angle(q_target[self._base[2]] - self.q[self._base[2]])
        self.send_q(joint_ramp(self.spec, self.q, q_target, self.dt, speed=speed))

    # ------------------------------------------------------------------ base
    def drive(self, x: float, y: float, yaw: float, look_at: np.ndarray | None = None, legs: int | None = None) -> None:
        """Drive to (x, y, yaw) like a person: turn toward the goal, go in legs with pauses and a
        slight weave, overshoot, correct, then turn to the final heading. With ``look_at`` the
        torso keeps the eyes on that point (when the look-at solve succeeds)."""
        x0, y0, _ = self.q[self._base]
        d = np.array([x - x0, y - y0])
        dist = float(np.linalg.norm(d))
        if dist > 0.3:
            heading = math.atan2(d[1], d[0])
            self._base_leg(x0, y0, heading, look_at)
            legs = legs or (1 if dist < 1.0 else int(self.rng.integers(2, 4)))
            u = d / dist
            over = self.rng.uniform(*self.style.overshoot_m)
            stops = np.sort(self.rng.uniform(0.3, 0.8, size=legs - 1))
            fractions = list(stops) + [1.0]
            for i, f in enumerate(fractions):
                end = np.array([x0, y0]) + d * f + (u * over if i == legs - 1 else 0.0)
                self._base_leg(end[0], end[1], heading, look_at, weave=True)
                self.pause()
        self._base_leg(x, y, yaw, look_at)
        self.pause(0.3)

    def _base_leg(self, x: float, y: float, yaw: float, look_at: np.ndarray | None, weave: bool = False) -> None:
        q_to = self.q.copy()
        q_to[self._base] = [x, y, self.q[self._base[2]] + wrap_angle(yaw - self.q[self._base[2]])]
        path = joint_ramp(self.spec, self.q, q_to, self.dt, speed=self.rng.uniform(*self.style.drive_speed))
        if weave and len(path) > 4:
            start, end = self.q[self._base[:2]], q_to[self._base[:2]]
            u = (end - start) / max(np.linalg.norm(end - start), 1e-9)
            normal = np.array([-u[1], u[0]])
            s = np.linspace(0.0, 1.0, len(path))
            wobble = self.style.weave_m * np.sin(np.pi * s * self.rng.uniform(1.0, 2.0)) * np.sin(np.pi * s)
            path[:, self._base[:2]] += wobble[:, None] * normal
        if look_at is not None:
            q_look = self.q.copy()
            for k in range(len(path)):
                q_look = np.concatenate([path[k][:3], q_look[3:]])
                result = self.kin.solve_look_at(look_at, q_look, self.rng)
                if result.success or result.rot_err_rad < math.radians(10):
                    torso = self.spec.group_indices("torso")
                    step = np.clip(result.q[torso] - q_look[torso], -0.6 * self.dt * self.spec.velocity_limits()[torso],
                                   0.6 * self.dt * self.spec.velocity_limits()[torso])
                    q_look[torso] += step
                path[k] = q_look
        self.send_q(path)

    # ------------------------------------------------------------------ arms
    def solve(self, side: str, T_world_target: np.ndarray, with_torso: bool = False, q_seed: np.ndarray | None = None,
              tries: int = 8, check_collision: bool = True) -> np.ndarray:
        """An IK solution for one arm (optionally with the torso), collision-free unless
        ``check_collision`` is False (contact poses touch the object on purpose); raises if none."""
        seed = self.q if q_seed is None else q_seed
        reasons = []
        for k in range(tries):
            start = seed if k == 0 else self._jitter(seed, side, with_torso)
            solver = self.kin.solve_arm_torso if with_torso else self.kin.solve_arm
            result = solver(side, T_world_target, start, self.rng)
            if not result.success:
                reasons.append(result.reason)
                continue
            if check_collision and self.world is not None and self.world.in_collision(result.q):
                report = self.world.check(result.q)
                pairs = report.self_pairs + report.scene_pairs + report.attached_pairs
                reasons.append("in collision: " + ", ".join(f"{a}-{b}" for a, b in pairs[:3]))
                continue
            return result.q
        raise OperatorError(f"the {side} arm cannot reach the scripted waypoint: {reasons[-1] if reasons else '?'}")

    def _jitter(self, q: np.ndarray, side: str, with_torso: bool) -> np.ndarray:
        out = q.copy()
        groups = [f"{side}_arm"] + (["torso"] if with_torso else [])
        for g in groups:
            idx = self.spec.group_indices(g)
            lo, hi = self.spec.limits(self.spec.joint_groups[g])
            out[idx] = np.clip(out[idx] + self.rng.normal(0.0, 0.4, len(idx)), lo, hi)
        return out

    def reach(self, side: str, T_world_target: np.ndarray, with_torso: bool = False, speed: float | None = None,
              noisy: bool = True) -> np.ndarray:
        """Move one arm (and the torso) to a pose in free space, in two human-ish strokes."""
        q_goal = self.solve(side, T_world_target, with_torso)
        if noisy:
            via = 0.5 * (self.q + q_goal)
            idx = self.spec.group_indices(f"{side}_arm")
            via[idx] += self.rng.normal(0.0, 5 * self.style.joint_noise_rad, len(idx))
            if self.world is None or not self.world.in_collision(via):
                self.move_q(via, speed)
        self.move_q(q_goal, speed)
        return q_goal

    def line(self, side: str, T_world_target: np.ndarray, speed_mps: float = 0.06, with_torso: bool = False) -> None:
        """Move the eef along a straight line to ``T_world_target`` (contact motions), IK every step."""
        frame = self.spec.arms[side].eef_frame
        T0 = self.kin.fk(self.q, frame)
        dist = float(np.linalg.norm(T_world_target[:3, 3] - T0[:3, 3]))
        n = max(2, int(math.ceil(dist / (speed_mps * self.dt))))
        q0, q1 = matrix_to_quat(T0[:3, :3]), matrix_to_quat(T_world_target[:3, :3])
        if float(np.dot(q0, q1)) < 0.0:
            q1 = -q1
        q = self.q.copy()
        path = []
        for s in np.linspace(0.0, 1.0, n + 1)[1:]:
            T = np.eye(4)
            T[:3, 3] = (1 - s) * T0[:3, 3] + s * T_world_target[:3, 3]
            quat = (1 - s) * q0 + s * q1
            T[:3, :3] = quat_to_matrix(quat / np.linalg.norm(quat))
            solver = self.kin.solve_arm_torso if with_torso else self.kin.solve_arm
            result = solver(side, T, q, self.rng)
            if not result.success:
                raise OperatorError(f"the {side} arm cannot follow the straight line: {result.reason}")
            q = result.q
            path.append(q)
        self.send_q(np.array(path))

    def retract(self, keyframe: str = "canonical", sides: tuple[str, ...] = ("left", "right"), torso: bool = True,
                speed: float | None = None) -> None:
        q = self.q.copy()
        target = self.spec.keyframe_q(keyframe)
        groups = [f"{s}_arm" for s in sides] + (["torso"] if torso else [])
        for g in groups:
            idx = self.spec.group_indices(g)
            q[idx] = target[idx]
        self.move_q(q, speed)
