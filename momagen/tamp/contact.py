"""Executing the contact part of a phase: differential-IK tracking of transformed source poses,
retraction afterwards, and the held-object check between phases.

Tracking (:func:`track_contact`) follows the original MoMaGen: one damped least-squares step per
control step toward the next transformed pose, on the *commanded* configuration ``q_cmd`` (what
the position controllers are asked for, so the result does not depend on how far the simulated
arm lags). Per active arm, with ``J`` its 6x6 world-aligned eef Jacobian (torso held) and ``e``
the pose error to the target (position in m; rotation ``log3(R_target R_eef^T)`` in rad, both in
world axes)::

    W  = diag(1, 1, 1, w, w, w)                       w = rot_weight_m (m per rad)
    dq = (W J)^T ((W J)(W J)^T + damping_m^2 I)^-1 W e

repeated up to ``max_inner_iters`` times within the control step while the error exceeds the
inner tolerance, the accumulated change clipped to ``speed_fraction`` x the joint velocity
limits x dt and the result to the joint limits; a joint pinned at a limit that the step would push
further is dropped from ``J`` for that iteration (clipping it instead skews the other joints' step
and, at the elbow of a stretched arm, makes the arm wander off). The arms do not share joints when the torso is
held, so the two arms of a bimanual phase are solved independently and sent in the same action;
an idle arm keeps its commanded joints and gripper command.

Each control step's action goes through ``send`` (the generator's recorder, which steps the
simulator and records the step), so every simulated step is recorded. A step whose commanded
error, or simulated eef error, exceeds ``fail_pos_err_m`` / ``fail_rot_err_rad`` ends the
tracking with failure class ``execution``.

Measured on pick_cup's source contact (192 steps) on the shared 2-core machine: commanded error
< 0.5 mm / 0.2 deg, simulated eef < 5 mm (controller lag); 0.2-0.35 ms of IK per control step and
arm (up to 3 damped steps, each a pinocchio FK + Jacobian of ~30 us), against 1.5-2 ms for the
simulator step and recording.

Retraction (:func:`retract`) follows the annotation's ``retract_type`` as a smooth joint path
within the velocity limits, checked against a collision world when one is given, falling back
to the torso alone, then to nothing; it is logged and never fatal.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import pinocchio as pin

from momagen.errors import UnknownNameError
from momagen.planning.kinematics import IKOptions, Kinematics
from momagen.planning.motion import joint_ramp
from momagen.sim_backends.base import SimBackend
from momagen.taskspec.task import RETRACT_TYPES
from momagen.world.geometry import pose_error
from momagen.world.robot import SIDES, RobotSpec

log = logging.getLogger(__name__)

EXECUTION_FAILURE = "execution"
HELD_OBJECT_LOST = "held_object_lost"
Send = Callable[[np.ndarray], None]


@dataclass(frozen=True)
class ContactOptions:
    """Settings of the contact tracker. Lengths in m, angles in rad."""

    damping_m: float = 0.01
    """Damping lambda of the least-squares step (m): limits joint speed near singularities."""
    rot_weight_m: float = 0.3
    """Metres of position error worth one radian of rotation error."""
    max_inner_iters: int = 3
    """Damped steps per control step at most (more when the target moves fast or the arm lagged)."""
    inner_pos_tol_m: float = 5e-4
    """Inner iterations stop once the commanded eef is this close to the target ..."""
    inner_rot_tol_rad: float = math.radians(0.3)
    """... and this close in orientation."""
    speed_fraction: float = 0.9
    """Largest joint change per control step, as a fraction of the URDF velocity limit x dt."""
    fail_pos_err_m: float = 0.03
    """Position error (commanded or simulated) beyond which tracking fails."""
    fail_rot_err_rad: float = math.radians(15.0)
    """Orientation error beyond which tracking fails."""
    check_simulated: bool = True
    """Also fail when the simulated eef (``backend.link_pose``) strays beyond the tolerances."""


@dataclass(frozen=True)
class ContactResult:
    """Outcome of :func:`track_contact`.

    ``max_pos_err_m`` / ``max_rot_err_rad``: worst error of the commanded configuration's eef to
    its target over steps and arms (the IK residual); ``max_sim_*``: the same for the simulated eef
    after each step (includes the controllers' lag). ``ik_time_s``: time spent in IK."""

    success: bool
    q_cmd_final: np.ndarray
    steps: int
    max_pos_err_m: float
    max_rot_err_rad: float
    reason: str
    max_sim_pos_err_m: float = 0.0
    max_sim_rot_err_rad: float = 0.0
    gripper_final: dict[str, float] = field(default_factory=dict)
    ik_time_s: float = 0.0
    failure: str = ""
    """'' on success, else :data:`EXECUTION_FAILURE`."""


@dataclass(frozen=True)
class _Arm:
    side: str
    idx: np.ndarray
    joints: tuple[str, ...]
    frame: str
    lower: np.ndarray
    upper: np.ndarray
    max_step: np.ndarray


class ContactTracker:
    """The per-control-step differential IK of :func:`track_contact`, without the simulator."""

    def __init__(self, kin: Kinematics, dt: float, options: ContactOptions | None = None) -> None:
        self.kin, self.spec, self.dt = kin, kin.spec, float(dt)
        self.options = options or ContactOptions()
        self._arms = {}
        for side, arm in self.spec.arms.items():
            lower, upper = self.spec.limits(arm.joints)
            vmax = self.spec.velocity_limits(arm.joints)
            self._arms[side] = _Arm(side, self.spec.group_indices(f"{side}_arm"), arm.joints, arm.eef_frame, lower, upper,
                                    self.options.speed_fraction * vmax * self.dt)

    def error(self, q: np.ndarray, side: str, T_world_target: np.ndarray) -> tuple[float, float]:
        """Position (m) and orientation (rad) error of the arm's eef at ``q`` to ``T_world_target``."""
        return pose_error(self.kin.fk(q, self._arms[side].frame), T_world_target)

    def step(self, q_cmd: np.ndarray, targets: Mapping[str, np.ndarray]) -> tuple[np.ndarray, dict[str, tuple[float, float]]]:
        """One control step: the new commanded ``q`` (23,) and each arm's remaining (pos m, rot rad) error."""
        opt = self.options
        q = np.array(q_cmd, dtype=float)
        w, lam2 = opt.rot_weight_m, opt.damping_m ** 2
        errors = {}
        for side, T_target in targets.items():
            arm = self._arms[side]
            q0 = q[arm.idx].copy()
            lo, hi = np.maximum(arm.lower, q0 - arm.max_step), np.minimum(arm.upper, q0 + arm.max_step)
            for it in range(opt.max_inner_iters + 1):
                T = self.kin.fk(q, arm.frame)
                e = np.empty(6)
                e[:3] = T_target[:3, 3] - T[:3, 3]
                e[3:] = pin.log3(T_target[:3, :3] @ T[:3, :3].T)
                pos, rot = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
                if it == opt.max_inner_iters or (pos <= opt.inner_pos_tol_m and rot <= opt.inner_rot_tol_rad):
                    break
                J = self.kin.jacobian(q, arm.frame, arm.joints)
                J[3:] *= w
                e[3:] *= w
                dq = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(6), e)
                qa = q[arm.idx]
                pinned = ((qa <= arm.lower + 1e-6) & (dq < 0)) | ((qa >= arm.upper - 1e-6) & (dq > 0))
                if pinned.any():  # a joint held at its limit: solve with the others, or clipping skews the step
                    J[:, pinned] = 0.0
                    dq = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(6), e)
                q[arm.idx] = np.clip(qa + dq, lo, hi)
            errors[side] = (pos, rot)
        return q, errors


def held_gripper_commands(backend: SimBackend) -> dict[str, float]:
    """A gripper command per side that keeps the current grasp: closed (+1) if it holds something, else open (-1)."""
    return {s: (1.0 if backend.held_object(s) is not None else -1.0) for s in SIDES}


def q_from_action(spec: RobotSpec, action: np.ndarray, q_like: np.ndarray) -> np.ndarray:
    """The commanded configuration of a 21-D ``action``: its joint targets over ``q_like`` (which supplies the fingers)."""
    q = np.array(q_like, dtype=float)
    for group, sl in spec.action_slices().items():
        if not group.endswith("gripper"):
            q[spec.group_indices(group)] = action[sl]
    return q


def track_contact(backend: SimBackend, kin: Kinematics, spec: RobotSpec, q_cmd: np.ndarray,
                  targets: Mapping[str, np.ndarray], gripper_cmds: Mapping[str, np.ndarray], send: Send,
                  options: ContactOptions | None = None, hold_grippers: Mapping[str, float] | None = None) -> ContactResult:
    """Track per-arm world eef targets ``targets[side]`` (K, 4, 4) from the commanded ``q_cmd`` (23,).

    Row 0 is where the arm starts (the pregrasp); control step ``i = 1 .. K-1`` aims at row ``i``
    with gripper command ``gripper_cmds[side][i - 1]`` (the source's action from row i-1 to row
    i), so the replay keeps the source's timing: K - 1 actions, each sent through ``send``. Sides
    absent from ``targets`` hold their joints; sides absent from ``gripper_cmds`` hold
    ``hold_grippers[side]`` (default :func:`held_gripper_commands`)."""
    opt = options or ContactOptions()
    q = np.array(q_cmd, dtype=float)
    if q.shape != (len(spec.joint_names),):
        raise ValueError(f"q_cmd must have shape ({len(spec.joint_names)},), got {q.shape}")
    sides = [s for s in SIDES if s in targets]
    for s in targets:
        if s not in spec.arms:
            raise UnknownNameError("arm side", s, spec.arms)
    K = {np.shape(targets[s])[0] for s in sides}
    if len(K) > 1 or any(np.shape(targets[s])[1:] != (4, 4) for s in sides):
        raise ValueError(f"targets must be (K, 4, 4) with one K for all arms, got {[np.shape(targets[s]) for s in sides]}")
    n = K.pop() if K else 0
    for s, g in gripper_cmds.items():
        if s in targets and np.shape(g)[0] < n - 1:
            raise ValueError(f"gripper_cmds['{s}'] has {np.shape(g)[0]} rows, need at least {n - 1}")
    grippers = dict(hold_grippers) if hold_grippers is not None else held_gripper_commands(backend)
    tracker = ContactTracker(kin, backend.control_dt, opt)
    frames = {s: spec.arms[s].eef_frame for s in sides}
    worst, worst_sim, ik_time, steps = [0.0, 0.0], [0.0, 0.0], 0.0, 0

    def result(ok: bool, reason: str) -> ContactResult:
        return ContactResult(ok, q, steps, worst[0], worst[1], reason, worst_sim[0], worst_sim[1], dict(grippers),
                             ik_time, "" if ok else EXECUTION_FAILURE)

    for i in range(1, n):
        t0 = time.perf_counter()
        q, errors = tracker.step(q, {s: targets[s][i] for s in sides})
        ik_time += time.perf_counter() - t0
        for s in sides:
            if s in gripper_cmds:
                grippers[s] = float(gripper_cmds[s][i - 1])
        send(spec.action_from_q(q, (grippers["left"], grippers["right"])))
        steps += 1
        for s in sides:
            pos, rot = errors[s]
            worst[0], worst[1] = max(worst[0], pos), max(worst[1], rot)
            if pos > opt.fail_pos_err_m or rot > opt.fail_rot_err_rad:
                return result(False, f"the {s} arm cannot follow its contact poses: commanded error {pos * 1e3:.1f} mm / "
                                     f"{math.degrees(rot):.1f} deg at contact step {i} of {n - 1}")
            if opt.check_simulated:
                pos, rot = pose_error(backend.link_pose(frames[s]), targets[s][i])
                worst_sim[0], worst_sim[1] = max(worst_sim[0], pos), max(worst_sim[1], rot)
                if pos > opt.fail_pos_err_m or rot > opt.fail_rot_err_rad:
                    return result(False, f"the simulated {s} eef strays {pos * 1e3:.1f} mm / {math.degrees(rot):.1f} deg "
                                         f"from its contact pose at step {i} of {n - 1} (blocked?)")
    return result(True, f"tracked {n - 1} contact steps with {', '.join(sides) or 'no'} arm(s)")


def straight_line(T_from: np.ndarray, T_to: np.ndarray, step_m: float, step_rad: float) -> np.ndarray:
    """(K, 4, 4) poses from ``T_from`` to ``T_to`` (both included) on a straight line with the
    rotation slerped alongside, no step longer than ``step_m`` or turning more than ``step_rad``:
    DexMimicGen's task-space interpolation to the first contact pose."""
    dist = float(np.linalg.norm(T_to[:3, 3] - T_from[:3, 3]))
    rot = pin.log3(T_to[:3, :3] @ T_from[:3, :3].T)
    n = max(1, math.ceil(dist / step_m), math.ceil(float(np.linalg.norm(rot)) / step_rad))
    out = np.repeat(np.eye(4)[None], n + 1, axis=0)
    for k, a in enumerate(np.linspace(0.0, 1.0, n + 1)):
        out[k, :3, 3] = (1.0 - a) * T_from[:3, 3] + a * T_to[:3, 3]
        out[k, :3, :3] = pin.exp3(a * rot) @ T_from[:3, :3]
    return out


# ------------------------------------------------------------------ retraction

class CollisionChecker(Protocol):
    """What :func:`retract` needs of a collision world (:class:`momagen.planning.collision.CollisionWorld`)."""

    def in_collision(self, q: np.ndarray) -> bool: ...

    def check(self, q: np.ndarray) -> Any: ...


@dataclass(frozen=True)
class RetractResult:
    """Outcome of :func:`retract`. ``mode``: ``none`` (nothing moved), ``full`` (the annotated
    retraction) or ``torso_only`` (the fallback). ``success`` is True only for the annotated one
    (or ``no_retract``); a failed retraction is not fatal to the attempt."""

    success: bool
    reason: str
    steps: int
    q_cmd_final: np.ndarray
    mode: str = "none"


def _pairs(report: Any) -> set[tuple[str, str]]:
    return set(report.self_pairs) | set(report.scene_pairs) | set(report.attached_pairs)


def _ramp_problem(world: CollisionChecker | None, q_from: np.ndarray, qs: np.ndarray) -> str:
    """'' if no configuration of ``qs`` collides in ``world``, beyond pairs already touching at ``q_from``
    (fingers on an object just placed); else which pair collides."""
    if world is None:
        return ""
    allowed = _pairs(world.check(q_from)) if world.in_collision(q_from) else set()
    for k, q in enumerate(qs):
        if world.in_collision(q):
            new = sorted(_pairs(world.check(q)) - allowed)
            if new:
                return f"{new[0][0]}-{new[0][1]} collide at step {k + 1} of {len(qs)}"
    return ""


def _send_ramp(spec: RobotSpec, qs: np.ndarray, grippers: Mapping[str, float], send: Send) -> None:
    for q in qs:
        send(spec.action_from_q(q, (grippers["left"], grippers["right"])))


def _orientation_keeping_path(kin: Kinematics, q_cmd: np.ndarray, side: str, T_world_goal: np.ndarray,
                              torso_goal: np.ndarray, steps: int, dt: float) -> np.ndarray | None:
    """Joint path (N, 23) moving the eef on a straight line to ``T_world_goal`` at constant orientation
    while the torso ramps to ``torso_goal`` (cosine profile over ``steps``), tracked by the contact
    tracker's differential IK; None if the end is not reached within 5 mm / 2 degrees."""
    spec = kin.spec
    tracker = ContactTracker(kin, dt, ContactOptions(max_inner_iters=5))
    torso = spec.group_indices("torso")
    q = np.array(q_cmd, dtype=float)
    q0_torso = q[torso].copy()
    T0 = kin.fk(q, spec.arms[side].eef_frame)
    path = []
    profile = 0.5 - 0.5 * np.cos(np.linspace(0.0, math.pi, steps + 1)[1:])
    extra = np.ones(max(10, steps // 3))  # a few steps at the end if the arm lagged behind its speed limit
    for k, s in enumerate(np.concatenate([profile, extra])):
        q[torso] = q0_torso + s * (torso_goal - q0_torso)
        T = T_world_goal.copy()
        T[:3, 3] = T0[:3, 3] + s * (T_world_goal[:3, 3] - T0[:3, 3])
        q, err = tracker.step(q, {side: T})
        path.append(q)
        if k >= steps - 1 and err[side][0] <= 5e-3 and err[side][1] <= math.radians(2.0):
            return np.array(path)
    return None


def retract_paths(kin: Kinematics, q_cmd: np.ndarray, retract_type: str, side: str, q_start_of_arm_mp: np.ndarray | None,
                  dt: float, rng: np.random.Generator, speed: float = 0.6, tries: int = 3) -> Iterator[np.ndarray | str]:
    """Candidate joint paths (N, 23) of a retraction at the control rate (base and the other arm
    unchanged), best first; the reason there is none (a str) is yielded last.

    ``retract_to_canonical_pose``: a joint ramp of the torso and this arm to the 'canonical' keyframe.
    ``retract_to_start_of_arm_mp``: a joint ramp of this arm to ``q_start_of_arm_mp``'s arm joints.
    ``retract_to_canonical_pose_maintain_orn``: the eef to its canonical position (the one of the
    canonical keyframe) keeping its current world orientation: first a straight line at constant
    orientation tracked by differential IK while the torso ramps to canonical (the orientation then
    holds all the way, which is the point for a held pan); then joint ramps to up to ``tries``
    arm IK solutions of the end pose (orientation kept only at the end)."""
    spec = kin.spec
    torso, arm = spec.group_indices("torso"), spec.group_indices(f"{side}_arm")
    canon = spec.keyframe_q("canonical")
    q_cmd = np.asarray(q_cmd, dtype=float)
    goal = q_cmd.copy()
    if retract_type == "retract_to_start_of_arm_mp":
        if q_start_of_arm_mp is None:
            yield "no configuration of the start of the arm motion was given"
            return
        goal[arm] = np.asarray(q_start_of_arm_mp, float)[arm]
        yield joint_ramp(spec, q_cmd, goal, dt, speed)
        return
    goal[torso], goal[arm] = canon[torso], canon[arm]
    ramp = joint_ramp(spec, q_cmd, goal, dt, speed)
    if retract_type == "retract_to_canonical_pose":
        yield ramp
        return
    frame = spec.arms[side].eef_frame
    T_goal = kin.fk(goal, frame)
    T_goal[:3, :3] = kin.fk(q_cmd, frame)[:3, :3]
    line = _orientation_keeping_path(kin, q_cmd, side, T_goal, canon[torso], len(ramp), dt)
    if line is not None:
        yield line
    lower, upper = spec.limits(spec.arms[side].joints)
    found: list[np.ndarray] = [] if line is None else [line[-1]]
    for k in range(tries):
        seed = goal.copy()
        seed[arm] = q_cmd[arm] if k == 0 else rng.uniform(lower, upper)
        res = kin.solve_arm(side, T_goal, seed, rng, IKOptions(max_restarts=0))
        if res.success and all(np.max(np.abs(res.q[arm] - f[arm])) > 1e-2 for f in found):
            found.append(res.q)
            yield joint_ramp(spec, q_cmd, res.q, dt, speed)
    yield ("the canonical position is unreachable with the current orientation"
           + (" without collision" if found else ""))


def retract(backend: SimBackend, kin: Kinematics, spec: RobotSpec, q_cmd: np.ndarray, retract_type: str, side: str,
            q_start_of_arm_mp: np.ndarray | None, send: Send, world: CollisionChecker | None = None,
            grippers: Mapping[str, float] | None = None, rng: np.random.Generator | None = None,
            speed: float = 0.6) -> RetractResult:
    """Retract arm ``side`` after its contact segment as annotated (see :func:`retract_paths`).

    A smooth joint ramp (:func:`momagen.planning.motion.joint_ramp`, ``speed`` x the velocity limits)
    sent through ``send``, checked against ``world`` when given. When the annotated move is
    infeasible (IK, collision) the torso alone goes to its canonical pose; when that is too, nothing
    moves. Failures are logged, never raised. ``grippers`` default to :func:`held_gripper_commands`;
    ``rng`` (default seeded 0) drives IK restarts of the orientation-keeping goal."""
    if retract_type not in RETRACT_TYPES:
        raise UnknownNameError("retract type", retract_type, RETRACT_TYPES)
    q_cmd = np.array(q_cmd, dtype=float)
    if retract_type == "no_retract":
        return RetractResult(True, "no_retract", 0, q_cmd, "none")
    g = dict(grippers) if grippers is not None else held_gripper_commands(backend)
    rng = rng if rng is not None else np.random.default_rng(0)
    dt = backend.control_dt
    why = ""
    for qs in retract_paths(kin, q_cmd, retract_type, side, q_start_of_arm_mp, dt, rng, speed):
        if isinstance(qs, str):
            why = why or qs
            break
        problem = _ramp_problem(world, q_cmd, qs)
        if not problem:
            _send_ramp(spec, qs, g, send)
            return RetractResult(True, f"{retract_type} of the {side} arm", len(qs), qs[-1].copy(), "full")
        why = why or problem
    torso = spec.group_indices("torso")
    goal = q_cmd.copy()
    goal[torso] = spec.keyframe_q("canonical")[torso]
    qs = joint_ramp(spec, q_cmd, goal, dt, speed)
    problem = _ramp_problem(world, q_cmd, qs)
    if problem:
        log.warning("%s of the %s arm failed (%s); torso-only fallback too (%s): not retracting",
                    retract_type, side, why, problem)
        return RetractResult(False, f"{retract_type} infeasible ({why}); torso-only fallback infeasible ({problem})",
                             0, q_cmd, "none")
    _send_ramp(spec, qs, g, send)
    log.warning("%s of the %s arm failed (%s); retracted the torso only", retract_type, side, why)
    return RetractResult(False, f"{retract_type} infeasible ({why}); retracted the torso only", len(qs),
                         qs[-1].copy(), "torso_only")


# ------------------------------------------------------------------ held objects

def held_objects_ok(backend: SimBackend, phase: Any, later: Sequence[Any] = ()) -> tuple[bool, str]:
    """Does each active arm of ``phase`` hold exactly its ``attached_obj`` (None: nothing)?

    ``phase`` is a :class:`momagen.taskspec.task.Phase` or :class:`momagen.tamp.source.PhaseSegments`
    (anything with ``arms: {side: obj with attached_obj, or None}``). An idle arm may carry an object
    through a phase it does not act in: given the phases that follow (``later``), an idle arm must
    hold the ``attached_obj`` of its next active phase when that names one (so that an object lost
    while carried fails the phase it is lost in, not the phase that needs it); otherwise it is not
    checked. A mismatch is failure class :data:`HELD_OBJECT_LOST`."""
    problems = []
    for side in SIDES:
        arm = phase.arms.get(side)
        if arm is None:
            expected = next((p.arms[side].attached_obj for p in later if p.arms.get(side) is not None), None)
            held = backend.held_object(side)
            if expected is not None and held != expected:
                what = f"'{held}'" if held is not None else "nothing"
                problems.append(f"the idle {side} gripper holds {what}, expected {expected!r} (carried to a later phase)")
            continue
        held, expected = backend.held_object(side), arm.attached_obj
        if held != expected:
            what = f"'{held}'" if held is not None else "nothing"
            problems.append(f"the {side} gripper holds {what}, expected {repr(expected) if expected else 'nothing'}")
    return (not problems, "; ".join(problems) if problems else "held objects as annotated")
