"""One generation attempt: the paper's Algorithm 1 as a depth-first search that can back up.

For each phase of the source demo (in order), conditional samplers propose, in this order, a base
pose, arm and torso IK for the pregrasp and a subsample of the transformed contact poses, and an
eyes/torso pose at arrival; then motion and execution (drive, arm path to the pregrasp, contact
replay, held-object check, retraction) run in the simulator. A failing node backs up to its
parent's next candidate; a phase that cannot be solved backs up into the previous phase's choices
by restoring the state saved at that node (simulator, recorded steps, commands). The gate comes
first: when the current base already reaches the pregrasp and the target is visible, the robot
does not drive.

This module is only the search. Its collaborators each own one concern: the commanded robot and
its snapshots (:mod:`.command`), where the base goes and how it drives (:mod:`.navigation`), how
the arms reach, make contact and retract (:mod:`.manipulation`); the constraints come from a
:class:`~.methods.Method`, and the :class:`~.tree.SearchTree` owns budgets, timing and logging.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from momagen.io.demos import Demo
from momagen.planning.kinematics import Kinematics
from momagen.sim_backends import SimBackend
from momagen.tamp import contact, samplers, source
from momagen.tamp.command import Commander
from momagen.tamp.config import GenerationConfig
from momagen.tamp.constraints import TaskSuccess, VisibilityManipulating
from momagen.tamp.manipulation import Manipulator
from momagen.tamp.methods import Method
from momagen.tamp.monitor import ExecutionFailed
from momagen.tamp.navigation import Navigator
from momagen.tamp.search_log import SearchLog
from momagen.tamp.tree import BudgetExceeded, SearchTree
from momagen.taskspec.task import TaskSpec
from momagen.world.scene import SceneSpec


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
    tally: dict = field(default_factory=dict)  # the attempt's failures counted by cause (SearchTree.tally)
    failed_run: Demo | None = None  # with keep_failed: the longest execution of a failed attempt
    parts: dict[str, float] = field(default_factory=dict)  # Attempt.parts: the search's time in PARTS


class Attempt:
    """Everything one attempt needs; :meth:`run` executes it once in ``backend``."""

    def __init__(self, task: TaskSpec, source_demo: Demo, phases: tuple[source.PhaseSegments, ...], scene: SceneSpec,
                 backend: SimBackend, kin: Kinematics, method: Method, config: GenerationConfig, rng: np.random.Generator,
                 log: SearchLog | None = None, keep_failed: bool = False) -> None:
        self.phases, self.method, self.config, self.log = phases, method, config, log
        self.tree = SearchTree(config.max_nodes_per_attempt, config.max_seconds_per_attempt, log)
        self.cmd = Commander(task, scene, backend, config, rng, self.tree, keep_failed)
        self.source = source.SourceMotion.of(source_demo, phases, self.cmd.base_idx)
        self.navigator = Navigator(self.cmd, kin, method, self.source, log)
        self.arms = Manipulator(self.cmd, kin, method, self.source)
        self.visibility = VisibilityManipulating(config.visibility_threshold)

    def start(self) -> None:
        """Load the scene and start recording (see :meth:`.Commander.start`); the log gets the scene."""
        if self.log is not None:
            self.log.begin()
        self.renders_before = self.cmd.backend.render_s
        self.cmd.start()

    def run(self) -> AttemptResult:
        self.start()
        try:
            ok = self.solve_phase(0, parent=0)
        except BudgetExceeded as exc:
            last = self.tree.failure
            detail = f"; furthest failure: {last.kind} in phase {last.phase}: {last.reason}" if last else ""
            self.tree.fail("timeout", len(self.phases), f"{exc}{detail}", 1 << 30)
            ok = False
        cmd = self.cmd
        demo = cmd.steps.finish(success=True) if ok else None
        if not ok:
            cmd.keep_if_longest()
        failure = self.tree.failure
        kind = None if ok else (failure.kind if failure else "timeout")
        reason = "" if ok else (failure.reason if failure else "no candidate")
        phase = None if ok or failure is None else failure.phase
        tally = self.tree.tally(cmd.scene.names)
        return AttemptResult(ok, kind, reason, demo, len(cmd.steps), dict(self.tree.seconds), list(cmd.nav_steps),
                             list(cmd.marks), self.tree.summary(), phase, tally, None if ok else cmd.longest_failed,
                             self.parts(ok))

    def parts(self, ok: bool) -> dict[str, float]:
        """Where the search's time went, in parts that do not overlap (:data:`~.tree.PARTS` but the
        replay audit and the rest, which the caller adds): the kept pass is the demo's own steps."""
        tree, cmd = self.tree, self.cmd
        kept = cmd.kept_simulation_s() if ok else 0.0

        def own(*components: str) -> float:  # a component's time without the checks and renders inside it
            return sum(tree.seconds[c] - tree.nested[c] for c in components)
        return {"simulation_kept": kept, "simulation_abandoned": own("simulation") - kept,
                "planning_base": own("base_sampling", "base_planning"), "planning_arm": own("arm_ik", "arm_planning"),
                "collision_checks": cmd.world.query_s, "renders": cmd.backend.render_s - self.renders_before}

    # ------------------------------------------------------------------ the search over phases
    def solve_phase(self, i: int, parent: int) -> bool:
        """Solve phases ``i`` onwards below tree node ``parent``; on failure the state is as before."""
        cmd = self.cmd
        if i == len(self.phases):
            verdict = TaskSuccess().check(cmd.checker.success(), cmd.checker.reason())
            self.tree.add(parent, "task_success", {}, "ok" if verdict else "fail", verdict.reason, q=cmd.q_cmd)
            if not verdict:
                self.tree.fail("task_not_satisfied", i, verdict.reason, len(cmd.steps))
            return verdict.ok
        phase = self.phases[i]
        ok, reason = contact.held_objects_ok(cmd.backend, phase, self.phases[i + 1:])
        if not ok:
            self.tree.add(parent, "held_objects", {"phase": i}, "fail", reason, q=cmd.q_cmd)
            self.tree.fail("held_object_lost", i, reason, len(cmd.steps))
            return False
        cmd.sync_world()
        node = self.tree.add(parent, "phase", {"phase": i, "type": phase.type})
        executed = 0
        for plan in self.phase_plans(i, node):
            if executed >= self.config.plans_per_phase:
                break
            snap = cmd.snapshot()
            executed_ok = self.monitored_execute(i, plan)
            if executed_ok and self.solve_phase(i + 1, plan.node):
                self.tree.set_outcome(node, "ok", log=False)
                return True
            executed += len(cmd.steps) > snap.steps  # a plan that failed before simulating is free
            cmd.restore(snap)
            if executed_ok and not self.config.backtrack_phases:
                self.tree.set_outcome(node, "fail", "a later phase failed (backtrack_phases is off)", log=False)
                return False
        self.tree.set_outcome(node, "fail", "no plan of this phase led to success", log=False)
        return False

    def monitored_execute(self, i: int, plan: PhasePlan) -> bool:
        """:meth:`execute`, with the execution monitor's verdict (a collision, a knocked body) as the
        plan's failure. The robot may press on what the phase touches and on what it already holds."""
        cmd = self.cmd
        cmd.monitor.allowed = self.phases[i].touched_objects | {
            o for o in (cmd.backend.held_object(s) for s in cmd.spec.arms) if o is not None}
        try:
            return self.execute(i, plan)
        except ExecutionFailed as exc:
            self.tree.add(plan.node, "monitor", {}, "fail", exc.reason, q=cmd.q_cmd, cause=exc.kind, pairs=exc.pairs)
            self.tree.fail(exc.kind, i, exc.reason, len(self.cmd.steps))
            return False

    def execute(self, i: int, plan: PhasePlan) -> bool:
        """Drive (or replay the source's base), then the arms' approach, contact and retraction."""
        phase_start = len(self.cmd.steps)
        if plan.base_xyyaw is not None and not self.navigator.drive(i, plan.base_xyyaw, plan.q_arrive, plan.node,
                                                                    plan.replay):
            return False
        return self.arms.act(i, plan.q_pregrasp, plan.node, phase_start)

    # ------------------------------------------------------------------ candidates of one phase
    def phase_plans(self, i: int, parent: int) -> Iterator[PhasePlan]:
        """The gate first (stay where the robot is), then stances (or the source's base replayed)."""
        cmd, phase = self.cmd, self.phases[i]
        targets = self.arms.targets(phase, cmd.q_cmd)
        if not targets:  # only holding arms: nothing to plan
            yield PhasePlan(None, cmd.q_cmd.copy(), cmd.q_cmd.copy(), parent)
            return
        look_object = phase.look_object
        look_point = self.navigator.look_point(look_object, targets)
        if self.log is not None:
            self.log.set_target(look_point)
        side_targets = {s: [t[0]] + list(t[source.subsample_indices(len(t), self.config.contact_subsample)])
                        for s, t in targets.items()}
        if self.method.base == "replay":
            yield from self.replay_plans(i, parent, side_targets)
            return
        # The gate: stay where we are if the arms already reach and the target is in view. In the
        # robot frame (coordinated phases) the source's own torso and arms solve it: seed with them.
        robot_frame = look_object is None
        seed = cmd.q_cmd.copy()
        if robot_frame:
            moving = np.concatenate([cmd.torso_idx] + [cmd.spec.group_indices(f"{s}_arm") for s in targets])
            seed[moving] = self.source.pregrasp_q(i)[moving]
        stay = self.arms.ik_candidates(i, seed, side_targets, with_torso=robot_frame, n_seeds=1 + 2 * robot_frame)
        stay_q = next((c for c in stay if not isinstance(c, samplers.Rejection)), None)
        if stay_q is not None:
            frac = self.navigator.visible_fraction(cmd.q_cmd, look_object)  # arms as they are now: the arrival pose
            verdict = self.visibility.check(frac) if self.method.has("visibility_manipulating") and look_object else None
            node = self.tree.add(parent, "gate", {"visible": frac}, "ok" if verdict is None or verdict else "fail",
                                 "" if verdict is None or verdict else verdict.reason, q=stay_q)
            if verdict is None or verdict:
                yield PhasePlan(None, cmd.q_cmd.copy(), stay_q, node, frac)
        if look_object is None:  # coordinated motion in the robot frame: the base does not move
            if stay_q is None:
                reason = stay[-1].reason if stay else "no IK"
                self.tree.fail("arm_ik", i, reason, len(cmd.steps))
            return
        yield from self.stance_plans(i, parent, side_targets, look_point, look_object)

    def stance_plans(self, i: int, parent: int, side_targets: dict[str, list[np.ndarray]], look_point: np.ndarray,
                     look_object: str) -> Iterator[PhasePlan]:
        """base pose -> arm and torso IK at it -> eyes/torso at arrival, each level a node of the tree."""
        cmd, cfg = self.cmd, self.config
        flat_targets = [(s, T) for s, ts in side_targets.items() for T in ts]
        yielded, last_reason = 0, "no torso pose aims the eyes at the target"
        candidates = self.navigator.stances(i, flat_targets, look_point, look_object)
        if self.log is not None:
            self.log.set_candidates(self.tree, parent, candidates)
        if not candidates:
            self.tree.fail("base_sampling", i, f"all {cfg.base_candidates} base candidates rejected "
                                               f"({dict(self.tree.rejections)})", len(cmd.steps))
            return
        hold_vis = self.method.has("visibility_manipulating")
        for cand in candidates:
            # Seed: the source's torso and arms at its pregrasp (human-like). An arm that only holds
            # its object takes the source's configuration too (the arm path moves it there): where the
            # operator carried a plate is where it does not hit the shelf.
            q_base = self.source.pregrasp_q(i).copy()
            q_base[cmd.base_idx] = [cand.x, cand.y, cand.yaw]
            bnode = self.tree.add(parent, "base", {"xyyaw": [cand.x, cand.y, cand.yaw], "score": float(cand.score)},
                                  q=q_base)
            arms = self.arms.ik_candidates(i, q_base, side_targets, with_torso=True, n_seeds=cfg.arm_ik_candidates,
                                           hold=self.arms.holding_poses(i, q_base))
            from_here = False
            for q_pre in arms:
                if isinstance(q_pre, samplers.Rejection):
                    self.fail_node(bnode, "base_ik", q_pre)
                    last_reason = q_pre.reason
                    continue
                anode = self.tree.add(bnode, "base_ik", {"torso": [float(v) for v in q_pre[cmd.torso_idx]]}, "ok",
                                      q=q_pre)
                # The eyes at the arrival pose (new base, arms as they will arrive): the pregrasp's
                # torso if the target is in view from there, else torsos that aim the eyes at it.
                for q_arrive in self.navigator.arrival_candidates(i, q_pre, look_point):
                    frac = self.navigator.visible_fraction(q_arrive, look_object)
                    verdict = self.visibility.check(frac) if hold_vis else None
                    tnode = self.tree.add(anode, "torso", {"visible": frac, "torso": [float(v) for v in
                                                                                        q_arrive[cmd.torso_idx]]},
                                          "ok" if verdict is None or verdict else "fail",
                                          "" if verdict is None or verdict else verdict.reason, q=q_arrive)
                    if verdict is not None and not verdict:
                        last_reason = verdict.reason
                        continue
                    yielded += 1
                    if not from_here:
                        from_here = True
                        self.tree.set_outcome(bnode, "ok", log=False)
                    yield PhasePlan((cand.x, cand.y, cand.yaw), q_arrive, q_pre, tnode, frac)
                    break
            if not from_here:
                self.tree.set_outcome(bnode, "fail", last_reason, log=False)
        if yielded == 0:
            self.tree.fail("base_ik", i, f"no arm IK with the target in view from {len(candidates)} ranked base poses "
                                         f"(last: {last_reason})", len(cmd.steps))

    def replay_plans(self, i: int, parent: int, side_targets: dict[str, list[np.ndarray]]) -> Iterator[PhasePlan]:
        """MimicGen-style navigation: the source's base and torso from the phase start to its
        pregrasp, replayed open loop with the arms held where they are; then arm IK at where that
        leaves the robot (for methods that certify the approach) or none (they interpolate)."""
        cmd, phase = self.cmd, self.phases[i]
        end = self.source.pregrasp_step(i)
        body = np.concatenate([cmd.base_idx, cmd.torso_idx])
        rows = np.repeat(cmd.q_cmd[None], end - phase.start_step + 1, axis=0)
        rows[:, body] = self.source.q[phase.start_step:end + 1][:, body]
        xyyaw = tuple(float(v) for v in rows[-1, cmd.base_idx])
        node = self.tree.add(parent, "base_replay", {"steps": int(len(rows) - 1), "xyyaw": list(xyyaw)}, "ok", q=rows[-1])
        if self.method.approach == "interpolate":
            yield PhasePlan(xyyaw, rows[-1].copy(), None, node, replay=rows)
            return
        arms = self.arms.ik_candidates(i, rows[-1], side_targets, with_torso=False, n_seeds=self.config.arm_ik_candidates)
        last_reason, found = "no IK candidate", False
        for q_pre in arms:
            if isinstance(q_pre, samplers.Rejection):
                self.fail_node(node, "arm_ik", q_pre)
                last_reason = q_pre.reason
                continue
            found = True
            yield PhasePlan(xyyaw, rows[-1].copy(), q_pre, self.tree.add(node, "arm_ik", {}, "ok", q=q_pre), replay=rows)
        if not found:
            self.tree.fail("arm_ik", i, f"no arm IK from the replayed source base ({last_reason})", len(cmd.steps))

    def fail_node(self, parent: int, kind: str, rejection: samplers.Rejection) -> int:
        """A failed IK candidate as a node: the rejection's reason, stage (the cause), colliding pairs and
        the configuration it reached."""
        return self.tree.add(parent, kind, {}, "fail", rejection.reason, q=rejection.values.get("q"),
                             cause=rejection.stage, pairs=tuple(rejection.values.get("pairs", ())))
