"""The commanded robot of one generation attempt: what has been sent, recorded and checked so far.

:class:`Commander` owns the state every part of an attempt moves forward: the configuration and
gripper commands sent last (``q_cmd``, ``grippers``), the recorded steps, the task's success
checker, the planning world kept in step with the simulator, the steps that count as navigation
and the annotation marks of the phases done. It sends joint rows as 21-D actions (every simulated
step is recorded and checked by the :mod:`~.monitor`), follows collision-free joint paths (OMPL) within the velocity limits, and
snapshots and restores all of it, simulator state included, so that the search can back up.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from momagen.io.demos import Demo, StepRecorder
from momagen.planning import motion
from momagen.planning.collision import CollisionWorld
from momagen.sim_backends import SimBackend
from momagen.tamp.config import GenerationConfig
from momagen.tamp.monitor import ExecutionMonitor
from momagen.tamp.tree import SearchTree
from momagen.taskspec.predicates import make_checker
from momagen.taskspec.task import TaskSpec
from momagen.world.geometry import T_inv
from momagen.world.scene import SceneSpec

Marks = dict[str, tuple[int, int, int]]
"""Per arm of a finished phase: (phase start, contact start, contact end) step."""


@dataclass
class Snapshot:
    """Everything :meth:`Commander.restore` needs to put an attempt back where it was."""

    sim: object
    steps: int
    q_cmd: np.ndarray
    grippers: list[float]
    nav_steps: list[tuple[int, int, str]]
    marks: list[Marks]
    checker: object


class Commander:
    """The commanded robot of one attempt in ``backend`` (see the module docstring)."""

    def __init__(self, task: TaskSpec, scene: SceneSpec, backend: SimBackend, config: GenerationConfig,
                 rng: np.random.Generator, tree: SearchTree, keep_failed: bool = False) -> None:
        self.task, self.scene, self.backend, self.config, self.rng, self.tree = task, scene, backend, config, rng, tree
        self.spec = task.robot
        self.base_idx = self.spec.group_indices("base")
        self.torso_idx = self.spec.group_indices("torso")
        # Joints the action commands by position (gripper fingers follow the gripper command instead).
        self.commanded = np.concatenate([self.spec.group_indices(g) for g, _ in self.spec.action_layout
                                         if not g.endswith("gripper")])
        self.nav_steps: list[tuple[int, int, str]] = []  # (start, end, target object) per drive
        self.marks: list[Marks] = []
        self.keep_failed = keep_failed
        self.longest_failed: Demo | None = None
        """With ``keep_failed``: the longest execution that was backed out of (or the attempt ended in)."""

    def start(self) -> None:
        """Load the scene and start recording: the robot where the scene puts it, nothing commanded yet."""
        backend = self.backend
        backend.load_scene(self.scene)
        self.checker = make_checker(self.task)
        self.checker.reset(backend)
        self.steps = StepRecorder(backend, self.spec)
        self.world = CollisionWorld(self.spec, self.scene, base_margin_m=self.config.base_margin_m)
        self.q_cmd = backend.joint_positions().copy()
        self.grippers = [-1.0, -1.0]
        self.monitor = ExecutionMonitor(backend, [b.name for b in self.scene.bodies
                                                  if not b.is_static and b.name not in self.task.objects])
        self.step_s: list[float] = []  # wall time of each recorded step (simulation, checks, recording)
        self.tree.nested_clock = lambda: self.world.query_s + backend.render_s

    def kept_simulation_s(self) -> float:
        """Wall time of the recorded steps as they stand (the demo's own pass, once the search ends)."""
        return math.fsum(self.step_s[:len(self.steps)])

    # ------------------------------------------------------------------ sending
    def send(self, action: np.ndarray) -> None:
        """Apply and record one control step (every simulated step is recorded); raises
        :class:`~.monitor.ExecutionFailed` when the step knocked a body the task does not move."""
        before = self.tree.seconds["simulation"]
        try:
            with self.tree.timed("simulation"):
                self.steps.record(action)
                self.checker.update(self.backend)
                self.monitor.check(len(self.steps))
        finally:  # a step the monitor fails is recorded too (and backed out of with the others)
            self.step_s.append(self.tree.seconds["simulation"] - before)

    def send_q(self, qs: np.ndarray) -> None:
        """Send each row of ``qs`` (or one configuration) as the commanded configuration, grippers as they are."""
        for q in np.atleast_2d(qs):
            self.q_cmd = np.array(q, dtype=float)
            self.send(self.spec.action_from_q(self.q_cmd, (self.grippers[0], self.grippers[1])))

    def gripper_map(self) -> dict[str, float]:
        return {"left": self.grippers[0], "right": self.grippers[1]}

    def moving_joints(self, q_goal: np.ndarray) -> np.ndarray:
        """Indices of the position-commanded joints whose ``q_goal`` differs from the commanded q."""
        moving = np.flatnonzero(np.abs(q_goal - self.q_cmd) > 1e-9)
        return moving[np.isin(moving, self.commanded)]

    def same_heading_turns(self, q: np.ndarray) -> np.ndarray:
        """``q`` with its base heading moved by whole turns to the one nearest the commanded heading:
        headings are continuous along a drive, so a goal from a sampler may be 2 pi away from the
        same heading, and a joint-space path to it would spin the base round once."""
        q = np.array(q, dtype=float)
        k = self.base_idx[2]
        q[k] = self.q_cmd[k] + (q[k] - self.q_cmd[k] + math.pi) % (2 * math.pi) - math.pi
        return q

    def follow_joint_path(self, q_goal: np.ndarray, moving: np.ndarray) -> motion.PlanResult:
        """Plan a collision-free path of the joints ``moving`` to ``q_goal`` (OMPL, the others held)
        and, if one is found, send it within the velocity limits."""
        lo, hi = self.spec.limits()
        with self.tree.timed("arm_planning"):
            result = motion.plan_joints(motion.joint_validity(self.world, self.q_cmd, moving), self.q_cmd[moving],
                                        q_goal[moving], lo[moving], hi[moving], self.config.arm_plan_checks,
                                        int(self.rng.integers(1 << 31)))
        if result.success:
            path = motion.time_parametrize(result.path, self.spec.velocity_limits()[moving], self.backend.control_dt,
                                           self.config.arm_speed)[1:]
            qs = np.repeat(self.q_cmd[None], len(path), axis=0)
            qs[:, moving] = path
            self.send_q(qs)
        return result

    # ------------------------------------------------------------------ the planning world and backtracking
    def sync_world(self) -> None:
        """Planning world = simulator now: dynamic bodies where they are, held objects attached."""
        for side in list(self.world.attached):
            self.world.detach(side, self.q_cmd)  # placed where the simulator has it just below
        for body in self.scene.bodies:
            if not body.is_static:
                self.world.set_body_pose(body.name, self.backend.object_pose(body.name))
        for side in ("left", "right"):
            held = self.backend.held_object(side)
            if held is not None:
                T_world_eef = self.backend.link_pose(self.spec.arms[side].eef_frame)
                self.world.attach(side, held, T_inv(T_world_eef) @ self.backend.object_pose(held))

    def snapshot(self) -> Snapshot:
        return Snapshot(self.backend.save_state(), len(self.steps), self.q_cmd.copy(), list(self.grippers),
                        list(self.nav_steps), list(self.marks), copy.deepcopy(self.checker))

    def keep_if_longest(self) -> None:
        """With ``keep_failed``, remember what has been executed (a failed run) when it is the longest yet."""
        longest = self.longest_failed.num_steps if self.longest_failed is not None else 0
        if self.keep_failed and len(self.steps) > longest:
            self.longest_failed = self.steps.finish(success=False)

    def restore(self, snap: Snapshot) -> None:
        """Back to ``snap``: simulator state, recorded steps, commands, marks and checker, then the planning world."""
        self.keep_if_longest()
        with self.tree.timed("simulation"):  # PyBullet restores by re-running the steps since the load
            self.backend.restore_state(snap.sim)
        self.steps.truncate(snap.steps)
        del self.step_s[snap.steps:]
        self.q_cmd, self.grippers = snap.q_cmd, snap.grippers
        self.nav_steps, self.marks = snap.nav_steps, snap.marks
        self.checker = snap.checker
        self.sync_world()
