"""One generation attempt: the paper's Algorithm 1 as a depth-first search that can back up.

For each phase of the source demo (in order), conditional samplers propose, in this order, a base
pose, an eyes/torso pose and arm IK for the pregrasp and a subsample of the transformed contact
poses; then motion (base path, arm path to the pregrasp) and execution (contact replay, held-object
check, retraction) run in the simulator. A failing node backs up to its parent's next candidate; a
phase that cannot be solved backs up into the previous phase's choices by restoring the simulator
state saved at that node (and dropping the recorded steps after it). The gate comes first: when the
current base already reaches the pregrasp and the target is visible, the robot does not drive.

The search composes small pieces: samplers (:mod:`.samplers`), visibility (:mod:`.visibility`),
motion planning (:mod:`.motion`), source segments and contact replay (:mod:`.source`,
:mod:`.contact`), constraints (:mod:`.constraints`) chosen by a :class:`~.methods.Method`, and the
:class:`~.tree.SearchTree` that owns budgets, timing and logging.
"""

from __future__ import annotations

import copy
import logging
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from momagen.io.demos import Demo, StepRecorder
from momagen.planning import motion
from momagen.planning.collision import CollisionWorld
from momagen.planning.kinematics import IKOptions, Kinematics
from momagen.sim_backends import SimBackend
from momagen.tamp import contact, routes, samplers, source, visibility
from momagen.tamp.config import GenerationConfig
from momagen.tamp.constraints import (
    BimanualTiming,
    KinematicFeasibility,
    TaskSuccess,
    VisibilityManipulating,
)
from momagen.tamp.methods import Method
from momagen.tamp.tree import BudgetExceeded, SearchTree
from momagen.taskspec.predicates import make_checker
from momagen.taskspec.task import ROBOT_FRAME, TaskSpec
from momagen.world.geometry import T_from_xyyaw, T_inv, wrap_angle
from momagen.world.scene import SceneSpec

log = logging.getLogger(__name__)
# Feasibility IK of the pregrasp and the sampled contact poses: the pregrasp is a free-space
# waypoint and contact replay tracks the real targets step by step (failing beyond 3 cm / 15 deg),
# so a few mm and degrees are enough to certify reachability here.
LOOSE_IK = IKOptions(pos_tol_m=6e-3, rot_tol_rad=math.radians(4.0), max_restarts=4)


@dataclass
class PhasePlan:
    """A candidate for one phase: where to stand (None: stay), the arrival and pregrasp
    configurations (``q_pregrasp`` None: the arms interpolate to their first contact pose), and
    for base-replay methods the configurations to replay instead of a planned drive."""

    base_xyyaw: tuple[float, float, float] | None
    q_arrive: np.ndarray
    q_pregrasp: np.ndarray | None
    node: int
    visible_fraction: float = float("nan")
    replay: np.ndarray | None = None


@dataclass
class AttemptResult:
    success: bool
    failure: str | None
    reason: str
    demo: Demo | None
    steps: int
    seconds: dict[str, float]
    nav_steps: list[tuple[int, int, str]] = field(default_factory=list)  # (start, end, target object) per drive
    marks: list[dict[str, tuple[int, int, int]]] = field(default_factory=list)  # per phase: side -> (start, mp_end, end)
    tree: dict = field(default_factory=dict)
    failure_phase: int | None = None  # phase index of the reported failure (== number of phases: at the end)


class Attempt:
    """Everything one attempt needs; :meth:`run` executes it once in ``backend``."""

    def __init__(self, task: TaskSpec, source_demo: Demo, phases: tuple[source.PhaseSegments, ...], scene: SceneSpec,
                 backend: SimBackend, kin: Kinematics, method: Method, config: GenerationConfig, rng: np.random.Generator,
                 recorder=None, entity: str = "attempt") -> None:
        self.task, self.phases, self.scene, self.backend = task, phases, scene, backend
        self.source_q = np.concatenate([source_demo.obs.q, source_demo.final.q])  # (T + 1, n): rows of steps 0..T
        self.spec = task.robot
        self.kin, self.method, self.config, self.rng = kin, method, config, rng
        self.tree = SearchTree(config.max_nodes_per_attempt, config.max_seconds_per_attempt, recorder, entity)
        self.recorder = recorder
        self.entity = entity
        self.base_idx = self.spec.group_indices("base")
        self.torso_idx = self.spec.group_indices("torso")
        # Joints the action commands by position (gripper fingers follow the gripper command instead).
        self.commanded = np.concatenate([self.spec.group_indices(g) for g, _ in self.spec.action_layout
                                         if not g.endswith("gripper")])
        self.kinematic = KinematicFeasibility()
        self.visibility = VisibilityManipulating(config.visibility_threshold)
        self.timing = BimanualTiming()
        self.nav_steps: list[tuple[int, int, str]] = []
        self.grids: dict[tuple, routes.SightGrid] = {}
        self.marks: list[dict[str, tuple[int, int, int]]] = []

    # ------------------------------------------------------------------ running
    def start(self) -> None:
        """Load the scene and start recording: the robot where the scene puts it, nothing commanded yet."""
        backend = self.backend
        backend.load_scene(self.scene)
        self.checker = make_checker(self.task)
        self.checker.reset(backend)
        self.steps = StepRecorder(backend, self.spec)
        self.world = CollisionWorld(self.spec, self.scene)
        self.q_cmd = backend.joint_positions().copy()
        self.grippers = [-1.0, -1.0]

    def run(self) -> AttemptResult:
        self.start()
        try:
            ok = self.solve_phase(0, parent=0)
        except BudgetExceeded as exc:
            last = self.tree.failure
            detail = f"; furthest failure: {last.kind} in phase {last.phase}: {last.reason}" if last else ""
            self.tree.fail("timeout", len(self.phases), f"{exc}{detail}", 1 << 30)
            ok = False
        demo = self.steps.finish(success=True) if ok else None
        failure = self.tree.failure
        return AttemptResult(ok, None if ok else (failure.kind if failure else "timeout"),
                             "" if ok else (failure.reason if failure else "no candidate"), demo, len(self.steps),
                             dict(self.tree.seconds), list(self.nav_steps), list(self.marks), self.tree.summary(),
                             None if ok or failure is None else failure.phase)

    def send(self, action: np.ndarray) -> None:
        """Apply and record one control step (every simulated step is recorded)."""
        with self.tree.timed("simulation"):
            self.steps.record(action)
            self.checker.update(self.backend)

    def send_q(self, qs: np.ndarray) -> None:
        for q in np.atleast_2d(qs):
            self.q_cmd = np.array(q, dtype=float)
            self.send(self.spec.action_from_q(self.q_cmd, (self.grippers[0], self.grippers[1])))

    # ------------------------------------------------------------------ the search over phases
    def solve_phase(self, i: int, parent: int) -> bool:
        if i == len(self.phases):
            success, reason = self.checker.success(), self.checker.reason()
            verdict = TaskSuccess().check(success, reason)
            if not verdict:
                self.tree.fail("task_not_satisfied", i, verdict.reason, len(self.steps))
            return verdict.ok
        phase = self.phases[i]
        ok, reason = contact.held_objects_ok(self.backend, phase)
        if not ok:
            self.tree.fail("held_object_lost", i, reason, len(self.steps))
            return False
        self.sync_world()
        node = self.tree.add(parent, "phase", {"phase": i, "type": phase.type})
        executed = 0
        for plan in self.phase_plans(i, node):
            if executed >= self.config.plans_per_phase:
                break
            saved, saved_len = self.backend.save_state(), len(self.steps)
            saved_q, saved_grippers = self.q_cmd.copy(), list(self.grippers)
            saved_nav, saved_marks = list(self.nav_steps), list(self.marks)
            saved_checker = copy.deepcopy(self.checker)
            if self.execute(i, plan) and self.solve_phase(i + 1, plan.node):
                return True
            executed += len(self.steps) > saved_len  # a plan that failed before simulating is free
            self.backend.restore_state(saved)
            self.steps.truncate(saved_len)
            self.q_cmd, self.grippers = saved_q, saved_grippers
            self.nav_steps, self.marks = saved_nav, saved_marks
            self.checker = saved_checker
            self.sync_world()
        return False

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

    # ------------------------------------------------------------------ candidates of one phase
    def phase_targets(self, phase: source.PhaseSegments, q: np.ndarray) -> dict[str, np.ndarray]:
        """World eef targets (K, 4, 4) of each acting arm, from the current reference frames."""
        T_world_base = T_from_xyyaw(*q[self.base_idx])
        return {side: source.transform_segment(seg, source.reference_pose(self.backend, seg, T_world_base))
                for side, seg in phase.arms.items() if seg is not None and _acts(seg)}

    def phase_plans(self, i: int, parent: int) -> Iterator[PhasePlan]:
        phase = self.phases[i]
        targets = self.phase_targets(phase, self.q_cmd)
        if not targets:  # only holding arms: nothing to plan
            yield PhasePlan(None, self.q_cmd.copy(), self.q_cmd.copy(), parent)
            return
        look_object = _look_object(phase)
        look_point = self.look_point(look_object, targets)
        side_targets = {s: [t[0]] + list(t[source.subsample_indices(len(t), self.config.contact_subsample)])
                        for s, t in targets.items()}
        if self.method.base == "replay":
            yield from self.replay_plans(i, parent, side_targets)
            return
        # The gate: stay where we are if the arms already reach and the target is in view. In the
        # robot frame (coordinated phases) the source's own torso and arms solve it: seed with them.
        robot_frame = look_object is None
        seed = self.q_cmd.copy()
        if robot_frame:
            moving = np.concatenate([self.torso_idx] + [self.spec.group_indices(f"{s}_arm") for s in targets])
            seed[moving] = self.source_pregrasp_q(i)[moving]
        with self.tree.timed("arm_ik"):
            stay = list(samplers.arm_ik_candidates(self.kin, self.world, seed, side_targets, self.rng,
                                                   with_torso=robot_frame, n_seeds=1 + 2 * robot_frame,
                                                   target_object=self.contact_object(phase), options=LOOSE_IK))
        stay_q = next((c for c in stay if not isinstance(c, samplers.Rejection)), None)
        if stay_q is not None:
            frac = self.visible_fraction(self.q_cmd, look_object)  # arms as they are now: the arrival pose
            verdict = self.visibility.check(frac) if self.method.has("visibility_manipulating") and look_object else None
            node = self.tree.add(parent, "gate", {"visible": frac}, "ok" if verdict is None or verdict else "fail",
                                 "" if verdict is None or verdict else verdict.reason)
            if verdict is None or verdict:
                yield PhasePlan(None, self.q_cmd.copy(), stay_q, node, frac)
        if look_object is None:  # coordinated motion in the robot frame: the base does not move
            if stay_q is None:
                reason = stay[-1].reason if stay else "no IK"
                self.tree.fail("arm_ik", i, reason, len(self.steps))
            return
        yield from self.navigation_plans(i, parent, side_targets, look_point, look_object)

    def navigation_plans(self, i: int, parent: int, side_targets: dict[str, list[np.ndarray]], look_point: np.ndarray,
                         look_object: str) -> Iterator[PhasePlan]:
        cfg = self.config
        flat_targets = [(s, T) for s, ts in side_targets.items() for T in ts]
        yielded, last_reason = 0, "no torso pose aims the eyes at the target"
        with self.tree.timed("base_sampling"):
            stream = samplers.base_pose_candidates(self.spec, self.kin, self.world, flat_targets, look_point, self.rng,
                                                   n=cfg.base_candidates, q_current=self.q_cmd, backend=self.backend,
                                                   object_name=look_object, n_points=cfg.visibility_points)
            candidates = []
            for c in stream:
                if isinstance(c, samplers.Rejection):
                    self.tree.rejections[c.stage] += 1
                    continue
                candidates.append(c)
                if len(candidates) >= cfg.base_ik_top_k:
                    break
        candidates = self.source_relative_bases(i) + candidates
        if self.recorder is not None and candidates:
            self.recorder.log_points(f"{self.entity}/phase{i}/candidate_bases",
                                     np.array([[c.x, c.y, 0.02] for c in candidates]), radius=0.03)
        if not candidates:
            self.tree.fail("base_sampling", i, f"all {cfg.base_candidates} base candidates rejected "
                                               f"({dict(self.tree.rejections)})", len(self.steps))
            return
        target_object = self.contact_object(self.phases[i])
        hold_vis = self.method.has("visibility_manipulating")
        for cand in candidates:
            bnode = self.tree.add(parent, "base", {"xyyaw": [cand.x, cand.y, cand.yaw], "score": float(cand.score)})
            # Seed: the source's torso and arms at its pregrasp (human-like). An arm that only holds
            # its object takes the source's configuration too (the arm path moves it there): where the
            # operator carried a plate is where it does not hit the shelf.
            q_base = self.source_pregrasp_q(i).copy()
            q_base[self.base_idx] = [cand.x, cand.y, cand.yaw]
            # Arm and torso IK for the pregrasp and the sampled contact poses ...
            with self.tree.timed("arm_ik"):
                arms = list(samplers.arm_ik_candidates(self.kin, self.world, q_base, side_targets, self.rng,
                                                       with_torso=True, n_seeds=cfg.arm_ik_candidates,
                                                       target_object=target_object, options=LOOSE_IK,
                                                       hold=self.holding_poses(i, q_base)))
            for q_pre in arms:
                if isinstance(q_pre, samplers.Rejection):
                    self.tree.add(bnode, "arm_ik", {}, "fail", q_pre.reason)
                    last_reason = q_pre.reason
                    continue
                anode = self.tree.add(bnode, "arm_ik", {"torso": [float(v) for v in q_pre[self.torso_idx]]})
                # ... then the eyes at the arrival pose (new base, arms as they are now): the pregrasp's
                # torso if the target is in view from there, else torsos that aim the eyes at it.
                for q_arrive in self.arrival_candidates(i, q_pre, look_point):
                    frac = self.visible_fraction(q_arrive, look_object)
                    verdict = self.visibility.check(frac) if hold_vis else None
                    tnode = self.tree.add(anode, "torso", {"visible": frac, "torso": [float(v) for v in
                                                                                        q_arrive[self.torso_idx]]},
                                          "ok" if verdict is None or verdict else "fail",
                                          "" if verdict is None or verdict else verdict.reason)
                    if verdict is not None and not verdict:
                        last_reason = verdict.reason
                        continue
                    yielded += 1
                    yield PhasePlan((cand.x, cand.y, cand.yaw), q_arrive, q_pre, tnode, frac)
                    break
        if yielded == 0:
            self.tree.fail("base_ik", i, f"no arm IK with the target in view from {len(candidates)} ranked base poses "
                                         f"(last: {last_reason})", len(self.steps))

    def holding_poses(self, i: int, q_base: np.ndarray) -> dict[str, np.ndarray]:
        """Eef poses at ``q_base``'s base for the arms that only hold an object in phase ``i``: where
        the source held it relative to its base at the pregrasp (clear of the furniture it reached over)."""
        q_src = self.source_pregrasp_q(i)
        T_world_base = T_from_xyyaw(*q_base[self.base_idx])
        T_base_src = T_inv(T_from_xyyaw(*q_src[self.base_idx]))
        return {side: T_world_base @ T_base_src @ self.kin.fk(q_src, self.spec.arms[side].eef_frame)
                for side, seg in self.phases[i].arms.items()
                if seg is not None and not _acts(seg) and self.backend.held_object(side) is not None}

    def replay_plans(self, i: int, parent: int, side_targets: dict[str, list[np.ndarray]]) -> Iterator[PhasePlan]:
        """MimicGen-style navigation: the source's base and torso from the phase start to its
        pregrasp, replayed open loop with the arms held where they are; then arm IK at where that
        leaves the robot (for methods that certify the approach) or none (they interpolate)."""
        phase = self.phases[i]
        end = self.source_pregrasp_step(i)
        body = np.concatenate([self.base_idx, self.torso_idx])
        rows = np.repeat(self.q_cmd[None], end - phase.start_step + 1, axis=0)
        rows[:, body] = self.source_q[phase.start_step:end + 1][:, body]
        xyyaw = tuple(float(v) for v in rows[-1, self.base_idx])
        node = self.tree.add(parent, "base_replay", {"steps": int(len(rows) - 1), "xyyaw": list(xyyaw)})
        if self.method.approach == "interpolate":
            yield PhasePlan(xyyaw, rows[-1].copy(), None, node, replay=rows)
            return
        with self.tree.timed("arm_ik"):
            arms = list(samplers.arm_ik_candidates(self.kin, self.world, rows[-1], side_targets, self.rng, with_torso=False,
                                                   n_seeds=self.config.arm_ik_candidates,
                                                   target_object=self.contact_object(phase), options=LOOSE_IK))
        last_reason, found = "no IK candidate", False
        for q_pre in arms:
            if isinstance(q_pre, samplers.Rejection):
                self.tree.add(node, "arm_ik", {}, "fail", q_pre.reason)
                last_reason = q_pre.reason
                continue
            found = True
            yield PhasePlan(xyyaw, rows[-1].copy(), q_pre, self.tree.add(node, "arm_ik", {}), replay=rows)
        if not found:
            self.tree.fail("arm_ik", i, f"no arm IK from the replayed source base ({last_reason})", len(self.steps))

    def source_pregrasp_step(self, i: int) -> int:
        """The source demo's step at the pregrasp moment of phase ``i`` (its first acting arm's)."""
        steps = [seg.mp_end_step for seg in self.phases[i].arms.values() if seg is not None and _acts(seg)]
        return min(min(steps), len(self.source_q) - 1)

    def source_pregrasp_q(self, i: int) -> np.ndarray:
        """The source demo's configuration at the pregrasp moment of phase ``i``."""
        return self.source_q[self.source_pregrasp_step(i)]

    def source_relative_bases(self, i: int) -> list[samplers.BaseCandidate]:
        """Where the source stood relative to the phase's object, moved with the object (and a few
        perturbations of it): the operator's choice is usually a good one, so it is tried first."""
        seg = next((s for s in self.phases[i].arms.values() if s is not None and _acts(s)), None)
        if seg is None or seg.object_ref == ROBOT_FRAME:
            return []
        T_ref_new = source.effective_reference(seg, source.reference_pose(self.backend, seg))
        x, y, yaw = self.source_pregrasp_q(i)[self.base_idx]
        T_base_src = T_from_xyyaw(x, y, yaw)
        T_base_new = T_ref_new @ T_inv(seg.T_world_ref_src) @ T_base_src
        x0, y0, yaw0 = T_base_new[0, 3], T_base_new[1, 3], math.atan2(T_base_new[1, 0], T_base_new[0, 0])
        out = []
        for k in range(4):
            dx, dy, dyaw = (0.0, 0.0, 0.0) if k == 0 else (*self.rng.normal(0.0, 0.05, 2), self.rng.normal(0.0, 0.1))
            if not self.world.base_footprint_in_collision(x0 + dx, y0 + dy, yaw0 + dyaw):
                out.append(samplers.BaseCandidate(x0 + dx, y0 + dy, yaw0 + dyaw, float("inf"), float("nan"), float("nan")))
        return out

    def arrival_candidates(self, i: int, q_pre: np.ndarray, look_point: np.ndarray) -> Iterator[np.ndarray]:
        """Arrival configurations: base and torso of ``q_pre`` with the arms as they will arrive (in
        the source's carry pose when the method retracts before driving, else as they are now),
        then the same with torsos from look-at solves that aim the eyes at ``look_point``. Only
        collision-free ones are yielded (the drive ends in them)."""
        q_arrive = self.q_cmd.copy()
        carry = self.carry_pose(i) if self.method.has("retraction") else None
        if carry is not None:
            for side in self.spec.arms:
                idx = self.spec.group_indices(f"{side}_arm")
                q_arrive[idx] = carry[idx]
        q_arrive[self.base_idx] = q_pre[self.base_idx]
        q_arrive[self.torso_idx] = q_pre[self.torso_idx]
        if not self.world.in_collision(q_arrive):
            yield q_arrive
        with self.tree.timed("arm_ik"):
            looks = [q for q in samplers.torso_candidates(self.kin, q_arrive, look_point, self.rng,
                                                         self.config.torso_candidates)
                     if not isinstance(q, samplers.Rejection)]
        yield from (q for q in looks if not self.world.in_collision(q))

    def contact_object(self, phase: source.PhaseSegments) -> str | None:
        """The body the grippers touch on purpose in this phase (allowed to collide at contact poses)."""
        for seg in phase.arms.values():
            if seg is not None and _acts(seg):
                return seg.attached_obj or (seg.object_ref if seg.object_ref != ROBOT_FRAME else None)
        return None

    def look_point(self, obj: str | None, targets: dict[str, np.ndarray]) -> np.ndarray:
        if obj is not None:
            return self.backend.object_pose(obj)[:3, 3] + np.array([0.0, 0.0, 0.03])
        return np.mean([t[0][:3, 3] for t in targets.values()], axis=0)

    def visible_fraction(self, q: np.ndarray, obj: str | None) -> float:
        """Hard visibility at ``q``: fraction of the target's sample points seen by the eyes (ray cast)."""
        if obj is None:
            return 1.0
        cam = self.spec.cameras[self.spec.head_camera]
        points_body = visibility.object_surface_points(self.scene.body(obj), self.config.visibility_points,
                                                       np.random.default_rng(0))
        T_obj = self.backend.object_pose(obj)
        points = points_body @ T_obj[:3, :3].T + T_obj[:3, 3]
        with self.backend.state_saver():
            self.backend.set_robot_q(q)
            T_cam = self.backend.link_pose(cam.frame)
            return float(visibility.visible_fraction(self.backend, cam, T_cam, points, self.backend.object_id(obj)))

    # ------------------------------------------------------------------ execution of one plan
    def execute(self, i: int, plan: PhasePlan) -> bool:
        """Drive (or replay the source's base), then per group of arms the approach and the contact
        replay, then the retractions. With ``bimanual_timing`` the acting arms form one group that
        starts contact on the same step; without it (single-arm treatment) they act one by one."""
        phase = self.phases[i]
        phase_start = len(self.steps)
        if plan.base_xyyaw is not None and not self.drive(i, plan):
            return False
        acting = [s for s in self.spec.arms if s in self.phase_targets(phase, self.q_cmd)]
        together = self.method.has("bimanual_timing") or len(acting) < 2
        groups = [acting] if together else [[s] for s in acting]
        self.q_arm_mp_start = self.q_cmd.copy()
        marks: dict[str, tuple[int, int, int]] = {}
        node = self.tree.add(plan.node, "execute", {"phase": i, "arms": acting, "together": together})
        for sides in groups:
            if not self.approach(i, plan, sides, len(groups) > 1):
                return False
            start = len(self.steps)
            if not self.contact(i, phase, sides, node):
                return False
            marks |= {s: (phase_start, start, len(self.steps)) for s in sides}
        end = len(self.steps)
        self.marks.append(marks | {s: (phase_start, end, end) for s, seg in phase.arms.items()
                                   if seg is not None and s not in marks})
        if self.method.has("retraction"):
            self.retract(phase, node)
        return True

    def approach(self, i: int, plan: PhasePlan, sides: list[str], alone: bool) -> bool:
        """Bring the arms in ``sides`` to their first contact pose: a planned joint path to the
        plan's pregrasp IK, or a straight task-space line tracked by differential IK."""
        if not sides:
            return True
        if plan.q_pregrasp is None:
            return self.interpolate_arms(i, sides)
        q_goal = plan.q_pregrasp
        if alone:  # single-arm treatment: only this arm moves now; the other keeps its joints
            q_goal = self.q_cmd.copy()
            for s in sides:
                idx = self.spec.group_indices(f"{s}_arm")
                q_goal[idx] = plan.q_pregrasp[idx]
        return self.move_arms(i, q_goal, plan.node)

    def interpolate_arms(self, i: int, sides: list[str]) -> bool:
        """DexMimicGen's approach: from each arm's eef straight to its first contact pose (nothing
        is planned or collision-checked; the simulator finds out), the shorter line padded."""
        cfg = self.config
        first = {s: t[0] for s, t in self.phase_targets(self.phases[i], self.q_cmd).items() if s in sides}
        lines = {s: contact.straight_line(self.kin.fk(self.q_cmd, self.spec.arms[s].eef_frame), T,
                                          cfg.interpolation_step_m, cfg.interpolation_step_rad) for s, T in first.items()}
        n = max(len(v) for v in lines.values())
        lines = {s: np.concatenate([v, np.repeat(v[-1:], n - len(v), axis=0)]) for s, v in lines.items()}
        result = contact.track_contact(self.backend, self.kin, self.spec, self.q_cmd, lines, {}, self.send,
                                       hold_grippers=self.gripper_map())
        self.q_cmd = result.q_cmd_final
        if not result.success:
            self.tree.fail("arm_other", i, f"task-space interpolation to the first contact pose: {result.reason}",
                           len(self.steps))
        return result.success

    def carry_pose(self, i: int) -> np.ndarray | None:
        """Torso and arms of the source while it drove in phase ``i`` (its fastest base step between
        the phase start and the pregrasp): how the operator carried what it held. None if it did not drive."""
        start, end = self.phases[i].start_step, self.source_pregrasp_step(i)
        if end - start < 2:
            return None
        xy = self.source_q[start:end + 1][:, self.base_idx[:2]]
        speed = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        if speed.max() < 1e-3:
            return None
        return self.source_q[start + int(np.argmax(speed))]

    def carry_q(self, i: int) -> np.ndarray | None:
        """The commanded configuration with torso and arms in phase ``i``'s carry pose (the base
        where it is now); None if the source did not drive in that phase."""
        carry = self.carry_pose(i)
        if carry is None:
            return None
        q = self.q_cmd.copy()
        q[self.commanded] = carry[self.commanded]
        q[self.base_idx] = self.q_cmd[self.base_idx]
        return q

    def sighted_path(self, i: int, node: int, path: np.ndarray, point: np.ndarray, obj: str,
                     is_valid: Callable[[float, float, float], bool]) -> np.ndarray:
        """Soft visibility of the base path (:mod:`~.routes`): when the target is hidden from more
        than one cell of the planned ``path``, the cheapest route on the sight grid (headings towards
        the target, segments the grid's cells do not clear re-planned) replaces the path if it costs
        less. A ``base_route`` search node records both."""
        cfg = self.config
        grid = self.sight_grid(i, obj, point)
        if np.count_nonzero(~grid.seen_at(routes.densify(path[:, :2], cfg.route_cell_m))) <= 1:
            return path
        yaw_offset = wrap_angle(float(path[-1, 2]) - math.atan2(point[1] - path[-1, 1], point[0] - path[-1, 0]))

        def valid(p: np.ndarray) -> bool:
            return bool(is_valid(float(p[0]), float(p[1]), float(p[2])))

        w = cfg.route_hidden_weight
        before = routes.hidden_length(path[:, :2], grid)
        values = {"length_m": round(before[0], 2), "hidden_m": round(before[1], 2)}
        route = routes.grid_route(grid, path[0, :2], path[-1, :2], w)
        if route is None:
            self.tree.add(node, "base_route", values, "kept", "start and goal not connected on the sight grid")
            return path
        facing = lambda xy: _facing(xy, point, yaw_offset)  # noqa: E731
        route = routes.shortcut(route, grid, w, lambda a, b: motion.interpolate_check(
            valid, facing(a)[0], facing(b)[0], 2 * motion.BASE_RESOLUTION_M, yaw_index=2))
        waypoints = facing(route)
        waypoints[0], waypoints[-1] = path[0], path[-1]
        # The grid's cells were cleared heading straight at the target, the route's waypoints head at
        # it plus the goal's offset: a waypoint where the driving robot then collides is dropped.
        waypoints = waypoints[[0, *(k for k in range(1, len(waypoints) - 1) if valid(waypoints[k])), len(waypoints) - 1]]
        pieces = [waypoints[:1]]
        for k in range(1, len(waypoints)):  # straight segments; where one collides, OMPL from there to the goal
            a, b = waypoints[k - 1], waypoints[k]
            if motion.interpolate_check(valid, a, b, motion.BASE_RESOLUTION_M, yaw_index=2):
                pieces.append(b[None])
                continue
            piece = motion.plan_base(is_valid, a, path[-1], self.room_bounds(), cfg.base_plan_checks // 2,
                                     int(self.rng.integers(1 << 31)))
            if not piece.success:
                self.tree.add(node, "base_route", values, "kept", f"no path from the route to the goal: {piece.reason}")
                return path
            pieces.append(piece.path[1:])
            break
        new = motion.unwrap_yaw(np.concatenate(pieces), 2)
        after = routes.hidden_length(new[:, :2], grid)
        values.update(route_length_m=round(after[0], 2), route_hidden_m=round(after[1], 2))
        if after[0] + w * after[1] >= before[0] + w * before[1]:
            self.tree.add(node, "base_route", values, "kept", "the planned path costs no more")
            return path
        self.tree.add(node, "base_route", values)
        return new

    def sight_grid(self, i: int, obj: str, point: np.ndarray) -> routes.SightGrid:
        """The room's sight grid of ``obj`` for phase ``i``'s drive from the robot as it is now, in
        its driving pose (cached per configuration and object; cells are evaluated as they are
        needed): a cell is free where the robot in that pose clears the scene facing ``point``."""
        key = (i, obj, *np.round(self.q_cmd, 3))
        if key not in self.grids:
            q_drive = self.q_cmd.copy()
            is_valid = motion.base_validity(self.world, q_drive, self.base_idx)
            free = lambda xy: np.array([is_valid(*p) for p in _facing(xy, point)], bool)  # noqa: E731
            self.grids[key] = routes.SightGrid(self.room_bounds(), self.config.route_cell_m, free,
                                                self.sightline_fn(q_drive, obj, point))
        return self.grids[key]

    def sightline_fn(self, q_drive: np.ndarray, obj: str, point: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """``seen(xy)``: whether ``obj`` is in sight from the eyes (at their height in ``q_drive``,
        moved towards the target by their offset ahead of the base) with the base at each of the
        (N, 2) floor points, the robot and what it holds being out of the way."""
        cam = self.spec.cameras[self.spec.head_camera]
        backend = self.backend
        with backend.state_saver():
            backend.set_robot_q(q_drive)
            eye = backend.link_pose(cam.frame)[:3, 3]
        base_xy, yaw = q_drive[self.base_idx[:2]], float(q_drive[self.base_idx[2]])
        ahead = float(np.dot(eye[:2] - base_xy, [math.cos(yaw), math.sin(yaw)]))
        points_body = visibility.object_surface_points(self.scene.body(obj), self.config.visibility_points // 3,
                                                       np.random.default_rng(0))
        points = visibility.transform_points(backend.object_pose(obj), points_body)
        away = np.array([b[1] for b in self.room_bounds()]) + 100.0
        held = [o for o in (backend.held_object(s) for s in self.spec.arms) if o is not None]

        def seen(xy: np.ndarray) -> np.ndarray:
            xy = np.asarray(xy, float).reshape(-1, 2)
            toward = point[:2] - xy
            toward /= np.maximum(np.linalg.norm(toward, axis=1, keepdims=True), 1e-9)
            eyes = np.column_stack([xy + ahead * toward, np.full(len(xy), eye[2])])
            with backend.state_saver():
                q = q_drive.copy()
                q[self.base_idx[:2]] = away
                backend.set_robot_q(q)
                for k, o in enumerate(held):
                    backend.set_object_pose(o, T_from_xyyaw(away[0] + k + 1, away[1], 0.0))
                return visibility.sightlines(backend, eyes, points, backend.object_id(obj), cam.near)
        return seen

    def gaze_drive(self, i: int, base_path: np.ndarray, q_arrive: np.ndarray, point: np.ndarray) -> np.ndarray:
        """Soft visibility for the drive along ``base_path``: first turn the torso (at the start base, on a
        collision-checked path) to aim the eyes at ``point``, or towards the side it will come round
        from when it is behind (:func:`~.visibility.aim_torso`), then time the drive with the torso
        blending from there to ``q_arrive``'s torso (:meth:`timed_drive`) and re-aim it along the way
        (:func:`~.visibility.gaze_torso_path`). Where that collides, the torso keeps the blend
        (:func:`~.visibility.clear_gaze_path`)."""
        rows = np.repeat(self.q_cmd[None], len(base_path), axis=0)
        rows[:, self.base_idx] = base_path
        with self.tree.timed("base_planning"):
            bearing = float(visibility.bearings_along(rows, self.base_idx, point[:2])[0])
            q_aim = self.q_cmd.copy()
            q_aim[self.torso_idx] = visibility.aim_torso(self.kin, self.q_cmd, point, bearing, self.rng)
        moving = self.moving_joints(q_aim)
        if moving.size and not self.follow_joint_path(q_aim, moving).success:
            log.info("phase %d: no path to aim the eyes before driving", i)
        qs = self.timed_drive(base_path, q_arrive[self.torso_idx])
        with self.tree.timed("base_planning"):
            return visibility.gaze_torso_path(self.kin, qs, point, self.rng, self.backend.control_dt,
                                              collides=self.world.in_collision)

    def timed_drive(self, base_path: np.ndarray, torso_end: np.ndarray | None = None) -> np.ndarray:
        """(T, n) commanded rows of the drive along ``base_path`` (the base at ``drive_speed`` of its
        limits, everything else as commanded now). With ``torso_end`` the torso blends linearly from
        where it is to it along the path at no more than ``arm_speed`` of its limits, and a short
        drive is slowed so that the torso arrives in time: row to row, no joint outruns its motor."""
        cfg, vel = self.config, self.spec.velocity_limits()
        cols, caps = [base_path], [cfg.drive_speed * vel[self.base_idx]]
        if torso_end is not None:
            progress = np.concatenate([[0.0], np.cumsum(np.max(np.abs(np.diff(base_path, axis=0)) / caps[0], axis=1))])
            s = progress / progress[-1] if progress[-1] > 0 else np.linspace(0.0, 1.0, len(base_path))
            cols.append((1 - s)[:, None] * self.q_cmd[self.torso_idx] + s[:, None] * np.asarray(torso_end, float))
            caps.append(cfg.arm_speed * vel[self.torso_idx])
        timed = motion.time_parametrize(np.column_stack(cols), np.concatenate(caps), self.backend.control_dt, 1.0,
                                        yaw_index=2, max_step=None)[1:]
        qs = np.repeat(self.q_cmd[None], len(timed), axis=0)
        qs[:, self.base_idx] = timed[:, :3]
        if torso_end is not None:
            qs[:, self.torso_idx] = timed[:, 3:]
        return qs

    def replay_drive(self, i: int, plan: PhasePlan) -> None:
        """Send the replayed base and torso rows open loop (after a short ramp onto the first one);
        the steps in which the base moves count as navigation."""
        replay = plan.replay.copy()
        replay[:, self.base_idx[2]] += self.same_heading_turns(replay[0])[self.base_idx[2]] - replay[0, self.base_idx[2]]
        ramp = motion.time_parametrize(np.stack([self.q_cmd, replay[0]]), self.spec.velocity_limits(),
                                       self.backend.control_dt, self.config.arm_speed)[1:]
        self.send_q(ramp)
        start = len(self.steps)
        self.send_q(replay[1:])
        base = plan.replay[:, self.base_idx]
        moved = np.flatnonzero(np.abs(np.diff(base, axis=0)).max(axis=1) > 1e-3)
        if moved.size:
            self.nav_steps.append((start + int(moved[0]), start + int(moved[-1]) + 1, _look_object(self.phases[i]) or ""))

    def drive(self, i: int, plan: PhasePlan) -> bool:
        cfg = self.config
        if plan.replay is not None:
            self.replay_drive(i, plan)
            return True
        look_object = _look_object(self.phases[i])
        gaze = self.method.has("visibility_navigating") and look_object is not None
        point = self.look_point(look_object, {}) if gaze else None
        node = self.tree.add(plan.node, "base_plan", {"goal": list(plan.base_xyyaw)})
        is_valid = self.to_driving_pose(i, plan, node)
        start = tuple(float(v) for v in self.q_cmd[self.base_idx])
        with self.tree.timed("base_planning"):
            result = motion.plan_base(is_valid, start, plan.base_xyyaw, self.room_bounds(), cfg.base_plan_checks,
                                      int(self.rng.integers(1 << 31)))
        if not result.success:
            self.tree.set_outcome(node, "fail", result.reason)
            self.tree.fail("base_plan", i, result.reason, len(self.steps))
            return False
        base_path = result.path
        if gaze:  # keep the target in sight where that is cheaper
            with self.tree.timed("base_planning"):
                base_path = self.sighted_path(i, node, base_path, point, look_object, is_valid)
        if self.recorder is not None:
            self.recorder.log_path(f"{self.entity}/phase{i}/base_path",
                                   np.column_stack([base_path[:, :2], np.full(len(base_path), 0.02)]))
        if gaze:  # face the target while driving where that stays collision free
            with self.tree.timed("base_planning"):
                base_path = visibility.face_target_path(base_path, point[:2], is_valid)
        qs = self.gaze_drive(i, base_path, plan.q_arrive, point) if gaze else self.timed_drive(base_path)
        start_step = len(self.steps)
        self.send_q(qs)
        self.nav_steps.append((start_step, len(self.steps), look_object or ""))
        # Settle the torso on the candidate's eyes pose.
        q_arrive = self.q_cmd.copy()
        q_arrive[self.torso_idx] = plan.q_arrive[self.torso_idx]
        self.send_q(motion.time_parametrize(np.stack([self.q_cmd, q_arrive]), self.spec.velocity_limits(),
                                            self.backend.control_dt, cfg.arm_speed)[1:])
        return True

    def to_driving_pose(self, i: int, plan: PhasePlan, node: int) -> Callable[[float, float, float], bool]:
        """Move the torso and arms, in one collision-checked joint path, to the pose the robot drives
        to ``plan``'s base in, and return the base validity in that pose.

        The pose is the source's carry pose of phase ``i`` (how the operator carried what it held)
        when the method retracts, else the current one. Where it collides at the base (a crouched
        torso lowers an arm onto the counter, a turned one swings the held plate into the shelf's)
        but does not with the plan's arrival torso, it takes the arrival torso: the compact pose is a
        soft constraint and reaching the base a hard one; a ``drive_pose`` node records it. When
        there is no joint path to the carry pose, the current pose (with the same rule) is next; with
        none, the robot drives as it is and the base planner reports the goal in collision."""
        carry = self.carry_q(i) if self.method.has("retraction") else None
        for q in ([] if carry is None else [carry]) + [self.q_cmd.copy()]:
            is_valid = motion.base_validity(self.world, q, self.base_idx)
            arrival = not is_valid(*plan.base_xyyaw)
            if arrival:  # q is a copy already (carry_q and q_cmd.copy())
                q[self.torso_idx] = plan.q_arrive[self.torso_idx]
                is_valid = motion.base_validity(self.world, q, self.base_idx)
                if not is_valid(*plan.base_xyyaw):
                    continue
            moving = self.moving_joints(q)
            result = self.follow_joint_path(q, moving) if moving.size else None
            ok = result is None or result.success
            if arrival:
                self.tree.add(node, "drive_pose", {"torso": [float(v) for v in q[self.torso_idx]]}, "ok" if ok else "fail",
                              "the driving pose collides at the goal; the torso takes its arrival pose before driving"
                              if ok else f"no path to the arrival torso here: {result.reason}")
            if ok:
                return is_valid
            log.info("phase %d: no path to the driving pose (%s)", i, result.reason)
        return motion.base_validity(self.world, self.q_cmd, self.base_idx)

    def same_heading_turns(self, q: np.ndarray) -> np.ndarray:
        """``q`` with its base heading moved by whole turns to the one nearest the commanded heading:
        headings are continuous along a drive, so a goal from a sampler may be 2 pi away from the
        same heading, and a joint-space path to it would spin the base round once."""
        q = np.array(q, dtype=float)
        k = self.base_idx[2]
        q[k] = self.q_cmd[k] + (q[k] - self.q_cmd[k] + math.pi) % (2 * math.pi) - math.pi
        return q

    def gripper_map(self) -> dict[str, float]:
        return {"left": self.grippers[0], "right": self.grippers[1]}

    def move_arms(self, i: int, q_goal: np.ndarray, parent: int) -> bool:
        """A collision-free joint path from the commanded configuration to ``q_goal`` (OMPL)."""
        q_goal = self.same_heading_turns(q_goal)
        moving = self.moving_joints(q_goal)
        if moving.size == 0:
            return True
        verdict = self.kinematic.check(self.spec, q_goal, moving)
        if not verdict:
            self.tree.fail("arm_other", i, verdict.reason, len(self.steps))
            return False
        node = self.tree.add(parent, "arm_plan", {"joints": int(moving.size)})
        result = self.follow_joint_path(q_goal, moving)
        if not result.success:
            self.tree.set_outcome(node, "fail", result.reason)
            self.tree.fail(result.failure or "arm_plan", i, result.reason, len(self.steps))
        return result.success

    def moving_joints(self, q_goal: np.ndarray) -> np.ndarray:
        """Indices of the position-commanded joints whose ``q_goal`` differs from the commanded q."""
        moving = np.flatnonzero(np.abs(q_goal - self.q_cmd) > 1e-9)
        return moving[np.isin(moving, self.commanded)]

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

    def contact(self, i: int, phase: source.PhaseSegments, sides: list[str], node: int) -> bool:
        """Replay the contact segments of ``sides`` (transformed to where their objects are now)."""
        targets = {s: t for s, t in self.phase_targets(phase, self.q_cmd).items() if s in sides}
        if not targets:
            return True
        if self.method.has("bimanual_timing"):
            verdict = self.timing.check({s: len(self.steps) for s in targets})
            if not verdict:
                self.tree.fail("execution", i, verdict.reason, len(self.steps))
                return False
        grippers = {s: phase.arms[s].gripper_cmd for s in targets}
        result = contact.track_contact(self.backend, self.kin, self.spec, self.q_cmd, targets, grippers, self.send,
                                       hold_grippers=self.gripper_map())
        self.q_cmd = result.q_cmd_final
        self.grippers = [result.gripper_final.get(s, g) for s, g in zip(("left", "right"), self.grippers)]
        if not result.success:
            self.tree.set_outcome(node, "fail", result.reason)
            self.tree.fail("execution", i, result.reason, len(self.steps))
        return result.success

    def retract(self, phase: source.PhaseSegments, node: int) -> None:
        """Each arm's retraction per annotation; logged, never fatal."""
        for side, seg in phase.arms.items():
            if seg is None or seg.retract_type == "no_retract":
                continue
            r = contact.retract(self.backend, self.kin, self.spec, self.q_cmd, seg.retract_type, side,
                                self.q_arm_mp_start, self.send, world=self.world, grippers=self.gripper_map(),
                                rng=self.rng, speed=self.config.arm_speed)
            self.q_cmd = r.q_cmd_final
            self.tree.add(node, "retract", {"side": side, "type": seg.retract_type}, "ok" if r.success else "fail", r.reason)

    def room_bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        floors = [b for b in self.scene.bodies if b.kind == "floor"]
        if not floors:
            return ((-10.0, 10.0), (-10.0, 10.0))
        f = floors[0]
        hx, hy = f.params["size"][0] / 2, f.params["size"][1] / 2
        x, y = f.T_world_body[0, 3], f.T_world_body[1, 3]
        return ((x - hx, x + hx), (y - hy, y + hy))


def _facing(xy: np.ndarray, point: np.ndarray, yaw_offset: float = 0.0) -> np.ndarray:
    """(N, 3) base poses at the floor points ``xy`` heading towards ``point`` (plus ``yaw_offset``)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    return np.column_stack([xy, np.arctan2(point[1] - xy[:, 1], point[0] - xy[:, 0]) + yaw_offset])


def _acts(seg: source.ArmSegment) -> bool:
    """An arm acts in a phase unless it only holds its object (no contact segment)."""
    return seg.term_step > seg.mp_end_step


def _look_object(phase: source.PhaseSegments) -> str | None:
    """The object the eyes should see in a phase: the first acting arm's reference object."""
    for seg in phase.arms.values():
        if seg is not None and _acts(seg) and seg.object_ref != ROBOT_FRAME:
            return seg.object_ref
    return None
