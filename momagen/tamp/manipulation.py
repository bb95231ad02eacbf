"""How the arms reach, make contact and retract, for one attempt.

:class:`Manipulator` turns a phase's source segments into world targets where their objects are
now, certifies them with arm (and torso) IK at a base (the pregrasp plus a subsample of the
contact poses), and executes a phase's arm part: the approach to the first contact pose (an OMPL
joint path to the pregrasp IK, or the interpolating baselines' straight task-space line), the
contact replay by differential IK, the bimanual timing of the arms that act together, and the
annotated retractions.
"""

from __future__ import annotations

import math

import numpy as np

from momagen.planning.kinematics import IKOptions, Kinematics
from momagen.tamp import arm_samplers, contact, samplers
from momagen.tamp.command import Commander
from momagen.tamp.constraints import BimanualTiming, KinematicFeasibility
from momagen.tamp.methods import Method
from momagen.tamp.source import PhaseSegments, SourceMotion, reference_pose, transform_segment
from momagen.world.geometry import T_from_xyyaw, T_inv

# Feasibility IK of the pregrasp and the sampled contact poses: the pregrasp is a free-space
# waypoint and contact replay tracks the real targets step by step (failing beyond 3 cm / 15 deg),
# so a few mm and degrees are enough to certify reachability here.
LOOSE_IK = IKOptions(pos_tol_m=6e-3, rot_tol_rad=math.radians(4.0), max_restarts=4)


class Manipulator:
    """Arm targets, arm IK and the arm part of executing a phase, moving the robot through ``cmd``."""

    def __init__(self, cmd: Commander, kin: Kinematics, method: Method, source: SourceMotion) -> None:
        self.cmd, self.kin, self.method, self.source = cmd, kin, method, source
        self.spec, self.backend, self.config, self.tree = cmd.spec, cmd.backend, cmd.config, cmd.tree
        self.kinematic = KinematicFeasibility()
        self.timing = BimanualTiming()
        self.q_arm_mp_start: np.ndarray | None = None

    # ------------------------------------------------------------------ targets and IK
    def targets(self, phase: PhaseSegments, q: np.ndarray) -> dict[str, np.ndarray]:
        """World eef targets (K, 4, 4) of each acting arm, from the current reference frames."""
        T_world_base = T_from_xyyaw(*q[self.cmd.base_idx])
        return {seg.side: transform_segment(seg, reference_pose(self.backend, seg, T_world_base))
                for seg in phase.acting}

    def ik_candidates(self, i: int, q_seed: np.ndarray, side_targets: dict[str, list[np.ndarray]], with_torso: bool,
                      n_seeds: int, hold: dict[str, np.ndarray] | None = None) -> list[np.ndarray | samplers.Rejection]:
        """Pregrasp configurations from ``q_seed`` at which every subsampled contact pose of phase
        ``i`` is reachable too (:func:`~.arm_samplers.arm_ik_candidates`), with their rejections."""
        with self.tree.timed("arm_ik"):
            return list(arm_samplers.arm_ik_candidates(self.kin, self.cmd.world, q_seed, side_targets, self.cmd.rng,
                                                   with_torso=with_torso, n_seeds=n_seeds,
                                                   target_object=self.source.phases[i].contact_object,
                                                   options=LOOSE_IK, hold=hold))

    def holding_poses(self, i: int, q_base: np.ndarray) -> dict[str, np.ndarray]:
        """Eef poses at ``q_base``'s base for the arms that only hold an object in phase ``i``: where
        the source held it relative to its base at the pregrasp (clear of the furniture it reached over)."""
        base_idx = self.cmd.base_idx
        q_src = self.source.pregrasp_q(i)
        T_world_base = T_from_xyyaw(*q_base[base_idx])
        T_base_src = T_inv(T_from_xyyaw(*q_src[base_idx]))
        return {side: T_world_base @ T_base_src @ self.kin.fk(q_src, self.spec.arms[side].eef_frame)
                for side, seg in self.source.phases[i].arms.items()
                if seg is not None and not seg.acts and self.backend.held_object(side) is not None}

    # ------------------------------------------------------------------ executing a phase's arm part
    def act(self, i: int, q_pregrasp: np.ndarray | None, node: int, phase_start: int) -> bool:
        """Per group of arms the approach and the contact replay, then the retractions. With
        ``bimanual_timing`` the acting arms form one group that starts contact on the same step;
        without it (single-arm treatment) they act one by one. The phase's marks go to ``cmd``."""
        cmd = self.cmd
        phase = self.source.phases[i]
        acting = [s for s in self.spec.arms if s in self.targets(phase, cmd.q_cmd)]
        together = self.method.has("bimanual_timing") or len(acting) < 2
        groups = [acting] if together else [[s] for s in acting]
        self.q_arm_mp_start = cmd.q_cmd.copy()
        marks: dict[str, tuple[int, int, int]] = {}
        exec_node = self.tree.add(node, "execute", {"phase": i, "arms": acting, "together": together})
        for sides in groups:
            if not self.approach(i, q_pregrasp, node, sides, len(groups) > 1, exec_node):
                return False
            start = len(cmd.steps)
            if not self.contact(i, phase, sides, exec_node):
                return False
            marks |= {s: (phase_start, start, len(cmd.steps)) for s in sides}
        end = len(cmd.steps)
        cmd.marks.append(marks | {s: (phase_start, end, end) for s, seg in phase.arms.items()
                                  if seg is not None and s not in marks})
        self.tree.set_outcome(exec_node, "ok", f"contact replayed, {end - phase_start} steps in the phase")
        if self.method.has("retraction"):
            self.retract(phase, exec_node)
        return True

    def approach(self, i: int, q_pregrasp: np.ndarray | None, node: int, sides: list[str], alone: bool,
                 exec_node: int) -> bool:
        """Bring the arms in ``sides`` to their first contact pose: a planned joint path to the
        pregrasp IK ``q_pregrasp`` (an ``arm_plan`` node under ``node``), or (None) a straight
        task-space line tracked by differential IK (its failure fails ``exec_node``)."""
        if not sides:
            return True
        if q_pregrasp is None:
            ok = self.interpolate_arms(i, sides)
            if not ok:
                self.tree.set_outcome(exec_node, "fail", self.tree.failure.reason if self.tree.failure else "",
                                      cause="interpolation")
            return ok
        q_goal = q_pregrasp
        if alone:  # single-arm treatment: only this arm moves now; the other keeps its joints
            q_goal = self.cmd.q_cmd.copy()
            for s in sides:
                idx = self.spec.group_indices(f"{s}_arm")
                q_goal[idx] = q_pregrasp[idx]
        ok = self.move_arms(i, q_goal, node)
        if not ok:  # the arm_plan node says why
            self.tree.set_outcome(exec_node, "fail", "no approach to the first contact pose", log=False)
        return ok

    def interpolate_arms(self, i: int, sides: list[str]) -> bool:
        """DexMimicGen's approach: from each arm's eef straight to its first contact pose (nothing
        is planned or collision-checked; the simulator finds out), the shorter line padded."""
        cfg, cmd = self.config, self.cmd
        first = {s: t[0] for s, t in self.targets(self.source.phases[i], cmd.q_cmd).items() if s in sides}
        lines = {s: contact.straight_line(self.kin.fk(cmd.q_cmd, self.spec.arms[s].eef_frame), T,
                                          cfg.interpolation_step_m, cfg.interpolation_step_rad) for s, T in first.items()}
        n = max(len(v) for v in lines.values())
        lines = {s: np.concatenate([v, np.repeat(v[-1:], n - len(v), axis=0)]) for s, v in lines.items()}
        result = contact.track_contact(self.backend, self.kin, self.spec, cmd.q_cmd, lines, {}, cmd.send,
                                       hold_grippers=cmd.gripper_map())
        cmd.q_cmd = result.q_cmd_final
        if not result.success:
            self.tree.fail("arm_other", i, f"task-space interpolation to the first contact pose: {result.reason}",
                           len(cmd.steps))
        return result.success

    def move_arms(self, i: int, q_goal: np.ndarray, parent: int) -> bool:
        """A collision-free joint path from the commanded configuration to ``q_goal`` (OMPL)."""
        cmd = self.cmd
        q_goal = cmd.same_heading_turns(q_goal)
        moving = cmd.moving_joints(q_goal)
        if moving.size == 0:
            return True
        verdict = self.kinematic.check(self.spec, q_goal, moving)
        if not verdict:
            self.tree.add(parent, "arm_plan", {"joints": int(moving.size)}, "fail", verdict.reason, q=q_goal,
                          cause="arm_other")
            self.tree.fail("arm_other", i, verdict.reason, len(cmd.steps))
            return False
        node = self.tree.add(parent, "arm_plan", {"joints": int(moving.size)}, q=q_goal)
        result = cmd.follow_joint_path(q_goal, moving)
        if result.success:
            self.tree.set_outcome(node, "ok", result.reason)
        else:
            self.tree.set_outcome(node, "fail", result.reason, cause=result.failure or "arm_plan")
            self.tree.fail(result.failure or "arm_plan", i, result.reason, len(cmd.steps))
        return result.success

    def contact(self, i: int, phase: PhaseSegments, sides: list[str], node: int) -> bool:
        """Replay the contact segments of ``sides`` (transformed to where their objects are now)."""
        cmd = self.cmd
        targets = {s: t for s, t in self.targets(phase, cmd.q_cmd).items() if s in sides}
        if not targets:
            return True
        if self.method.has("bimanual_timing"):
            verdict = self.timing.check({s: len(cmd.steps) for s in targets})
            if not verdict:
                self.tree.set_outcome(node, "fail", verdict.reason, cause="bimanual_timing")
                self.tree.fail("execution", i, verdict.reason, len(cmd.steps))
                return False
        grippers = {s: phase.arms[s].gripper_cmd for s in targets}
        result = contact.track_contact(self.backend, self.kin, self.spec, cmd.q_cmd, targets, grippers, cmd.send,
                                       hold_grippers=cmd.gripper_map())
        cmd.q_cmd = result.q_cmd_final
        cmd.grippers = [result.gripper_final.get(s, g) for s, g in zip(("left", "right"), cmd.grippers)]
        if not result.success:
            self.tree.set_outcome(node, "fail", result.reason)
            self.tree.fail("execution", i, result.reason, len(cmd.steps))
        return result.success

    def retract(self, phase: PhaseSegments, node: int) -> None:
        """Each arm's retraction per annotation; logged, never fatal."""
        cmd = self.cmd
        for side, seg in phase.arms.items():
            if seg is None or seg.retract_type == "no_retract":
                continue
            r = contact.retract(self.backend, self.kin, self.spec, cmd.q_cmd, seg.retract_type, side,
                                self.q_arm_mp_start, cmd.send, world=cmd.world, grippers=cmd.gripper_map(),
                                rng=cmd.rng, speed=self.config.arm_speed)
            cmd.q_cmd = r.q_cmd_final
            self.tree.add(node, "retract", {"side": side, "type": seg.retract_type}, "ok" if r.success else "fail", r.reason,
                          q=cmd.q_cmd)
