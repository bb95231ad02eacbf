"""Operator script of put_dishes_away: drive to the countertop, pinch plate A's rim with the right
hand and plate B's rim with the left, pull both plates in (kept level), drive to the shelf looking
at plate C, put B on C with the left hand, then A on B with the right hand.

How a plate is held. The jaw straddles the plate's vertical rim wall and closes radially across
it, from above. Each hand pinches the rim at the plate's outboard side (the right hand at the
point of the rim furthest to the robot's right), so the plate hangs inboard of the hand, and the
stack on the shelf is built with the left hand at its left and the right hand at its right.

The gripper is pitched forward by :data:`TILT` from straight down, about the radial axis the
fingers close along (so the finger pads stay parallel to the rim wall). Straight down is a thin
sliver of the R1 arm's workspace: the elbow bends one way only and the wrist pitches at most
94 deg, so with the fingers vertical the forearm may not rise above horizontal, which leaves the
hand a band about 10 cm high at each reach, whose top barely reaches the shelf board's height
with the torso fully up: it can put a plate down there but not carry it over the rim of the one
below. Pitched 40 deg forward the hand reaches over the countertop and into the shelf with
margin (30 deg leaves none for lifting a plate over the stack).

At the shelf the placing hand works outboard of its shoulder (reaching inboard, the upper arm
hits the chest), so the robot stands with the stack to its left for the left hand, then steps
0.22 m to the left for the right hand.

Every motion made while a plate is held is a task-space interpolation with IK at every control
step (or, while driving, rigid with the torso, which only turns about the vertical to aim the
eyes), so the held plates stay level.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np

from momagen.authoring.operator import Operator, OperatorError
from momagen.planning.kinematics import IKOptions
from momagen.taskspec.task import TaskSpec
from momagen.world.geometry import T_inv, make_T, matrix_to_quat, quat_to_matrix

RIM_MID = 0.1095  # radius (m) of the middle of the plate's rim wall (0.104..0.115)
TILT = math.radians(40.0)  # forward pitch of the gripper from straight down
FINGER_LOW = 0.045  # height of the fingers' lowest corner over the plate's bottom: 12 mm over the
# base disk (top at 0.033; the arm sags a few mm and the opening inner finger must not catch the
# disk), 10 mm down the rim wall (top at 0.055)
STACK_DZ = 0.033  # identical plates stack foot-on-base: foot height + base thickness
PRE_M = 0.05  # pregrasp / pre-place height above the contact pose (a held plate clears the rim below by 3 cm)
SIDES = ("left", "right")
MAX_JOINT_SPEED = 0.5  # fraction of the joint velocity limits a scripted task-space motion may use
TIGHT = IKOptions(pos_tol_m=3e-4, rot_tol_rad=math.radians(0.2))  # along held-plate paths: no drift
SIGN = {"left": 1.0, "right": -1.0}  # the robot's left is +y of its base frame


# ---------------------------------------------------------------------------------------- poses
def tcp_height() -> float:
    """Height (m) of the eef origin over the plate's bottom at the pinch: fingertips are 2 cm beyond
    it along eef x, the finger pads 2.6 cm wide along eef z."""
    return FINGER_LOW + 0.02 * math.cos(TILT) + 0.013 * math.sin(TILT)


def pinch(T_plate: np.ndarray, side: str, heading: float, up: float = 0.0) -> np.ndarray:
    """Eef pose pinching the rim of the level plate at ``T_plate`` on ``side``'s outboard side, for a
    robot facing ``heading`` (rad), ``up`` m above the pinch.

    eef x points down, pitched forward by :data:`TILT`; eef y (closing) is radial, towards the
    robot's left for both hands (the arms are mirror images and eef frames right-handed, so this
    gives mirror-image arm configurations)."""
    f = np.array([math.cos(heading), math.sin(heading), 0.0])
    left = np.array([-f[1], f[0], 0.0])
    u = SIGN[side] * left  # radial, towards the robot's ``side``
    x = math.sin(TILT) * f - math.cos(TILT) * np.array([0.0, 0.0, 1.0])
    R = np.stack([x, left, np.cross(x, left)], axis=1)
    p = T_plate[:3, 3] + RIM_MID * u + np.array([0.0, 0.0, tcp_height() + up])
    return make_T(p, R=R)


def level(T_plate: np.ndarray) -> np.ndarray:
    """The plate pose with its tilt removed (same position and heading)."""
    yaw = math.atan2(T_plate[1, 0], T_plate[0, 0])
    c, s = math.cos(yaw), math.sin(yaw)
    return make_T(T_plate[:3, 3], R=np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]))


def shifted(T: np.ndarray, d: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    out = T.copy()
    out[:3, 3] += np.asarray(d, float)
    return out


def T_base(q: np.ndarray, op: Operator) -> np.ndarray:
    x, y, yaw = q[op.spec.group_indices("base")]
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)


def in_base(op: Operator, q: np.ndarray, p_base: tuple[float, float, float], R_world: np.ndarray) -> np.ndarray:
    """World pose of a point given in the base frame of ``q``, with a world orientation."""
    return make_T((T_base(q, op) @ np.array([*p_base, 1.0]))[:3], R=R_world)


def eef(op: Operator, side: str, q: np.ndarray | None = None) -> np.ndarray:
    return op.kin.fk(op.q if q is None else q, op.spec.arms[side].eef_frame)


def _interp(T0: np.ndarray, T1: np.ndarray, s: float) -> np.ndarray:
    q0, q1 = matrix_to_quat(T0[:3, :3]), matrix_to_quat(T1[:3, :3])
    if float(np.dot(q0, q1)) < 0.0:
        q1 = -q1
    quat = (1 - s) * q0 + s * q1
    return make_T((1 - s) * T0[:3, 3] + s * T1[:3, 3], R=quat_to_matrix(quat / np.linalg.norm(quat)))


def _collision_text(op: Operator, q: np.ndarray) -> str:
    report = op.world.check(q)
    return ", ".join(f"{a}-{b}" for a, b in (report.self_pairs + report.scene_pairs + report.attached_pairs)[:4])


# ---------------------------------------------------------------------------------------- motions
def move(op: Operator, targets: dict[str, np.ndarray], torso: np.ndarray | None = None, speed_mps: float | None = None,
         check: bool = True, straight: bool = False) -> None:
    """Move the eefs of ``targets`` (world poses) while the torso (optionally) ramps to ``torso``; the
    other arm keeps its world pose (re-solved if the torso moves).

    The orientation of each eef is slerped from start to goal and IK runs every control step (arm
    only, seeded by the previous step), so a level gripper stays level. ``straight`` moves the eef
    origins along straight lines (contact motions); otherwise they follow the path the joints
    would take if interpolated to the goal configuration, which stays inside the arm's workspace
    where a straight line might leave it. With ``check`` every step is collision-checked against
    the planning world (held plates included) and a collision raises."""
    speed = speed_mps if speed_mps is not None else op.rng.uniform(0.10, 0.16)
    torso_idx = op.spec.group_indices("torso")
    q0 = op.q.copy()
    T0 = {s: eef(op, s) for s in SIDES}
    T1 = {s: targets.get(s, T0[s]) for s in SIDES}
    moving = [s for s in SIDES if s in targets or torso is not None]
    q1 = q0.copy()
    if torso is not None:
        q1[torso_idx] = torso
    if not straight:
        for side in moving:
            q1 = goal_q(op, side, T1[side], q1, check=False)
    dist = max(float(np.linalg.norm(T1[s][:3, 3] - T0[s][:3, 3])) for s in SIDES)
    angle = max(float(np.arccos(np.clip((np.trace(T0[s][:3, :3].T @ T1[s][:3, :3]) - 1) / 2, -1, 1))) for s in SIDES)
    joint_s = float(np.max(np.abs(q1 - q0)[3:] / (0.3 * op.spec.velocity_limits()[3:])))
    # A cosine time profile peaks at pi/2 of the mean speed.
    n = max(3, int(math.ceil(1.5 * max(dist / speed, angle / 0.5, joint_s) / op.dt)))
    profile = 0.5 - 0.5 * np.cos(np.linspace(0.0, math.pi, n + 1)[1:])
    limit = MAX_JOINT_SPEED * op.spec.velocity_limits() * op.dt

    def solve_at(s: float, q: np.ndarray) -> np.ndarray:
        q = q.copy()
        q_lin = (1 - s) * q0 + s * q1
        q[torso_idx] = q_lin[torso_idx]
        for side in moving:
            T = _interp(T0[side], T1[side], s)
            if not straight:
                T[:3, 3] = eef(op, side, q_lin)[:3, 3] + s * (T1[side][:3, 3] - eef(op, side, q1)[:3, 3])
            result = op.kin.solve_arm(side, T, q, op.rng, TIGHT)
            if not result.success:  # near the workspace's edge: the usual 1 mm / 1 deg
                result = op.kin.solve_arm(side, T, result.q, op.rng)
            if not result.success:
                raise OperatorError(f"the {side} arm cannot follow the scripted motion at s={s:.2f}: {result.reason}")
            q = result.q
        if check and op.world.in_collision(q):
            raise OperatorError(f"scripted motion in collision at s={s:.2f}: {_collision_text(op, q)}")
        return q

    # Where the arm passes near a wrist singularity the same eef motion needs fast wrist joints:
    # there the step is split so that no joint exceeds MAX_JOINT_SPEED of its limit (slowing down).
    q, path, s_prev = q0.copy(), [], 0.0
    for s in profile:
        q_next = solve_at(s, q)
        ratio = float(np.max(np.abs(q_next - q)[3:] / limit[3:]))
        if ratio > 1.0:
            for t in np.linspace(s_prev, s, int(math.ceil(ratio)) + 1)[1:-1]:
                q = solve_at(t, q)
                path.append(q)
            q_next = solve_at(s, q)
        q, s_prev = q_next, s
        path.append(q)
    op.send_q(np.array(path))


def goal_q(op: Operator, side: str, T: np.ndarray, q_seed: np.ndarray, check: bool = True, tries: int = 12) -> np.ndarray:
    """Arm-only IK for ``T`` closest to ``q_seed`` among a few solutions (collision-free with ``check``)."""
    best, idx = None, op.spec.group_indices(f"{side}_arm")
    for k in range(tries):
        seed = q_seed.copy()
        if k:
            lo, hi = op.spec.limits(op.spec.joint_groups[f"{side}_arm"])
            seed[idx] = np.clip(seed[idx] + op.rng.normal(0.0, 0.3, len(idx)), lo, hi)
        result = op.kin.solve_arm(side, T, seed, op.rng)
        if not result.success or (check and op.world.in_collision(result.q)):
            continue
        cost = float(np.abs(result.q[idx] - q_seed[idx]).sum())
        if best is None or cost < best[0]:
            best = (cost, result.q)
        if k >= 2 and best is not None:
            break
    if best is None:
        raise OperatorError(f"the {side} arm cannot reach the scripted pose")
    return best[1]


@contextlib.contextmanager
def torso_turns_only(op: Operator):
    """While active, the torso's pitch joints keep their values in whatever the operator sends: the
    look-at of :meth:`Operator.drive` turns the torso about the vertical only, so plates held by the
    arms (rigid with the torso) turn with it and stay level."""
    torso = op.spec.group_indices("torso")
    pitch = torso[:3]
    held = op.q[pitch].copy()
    send = op.send_q

    def send_turning(qs: np.ndarray) -> None:
        qs = np.array(np.atleast_2d(qs), dtype=float)
        qs[:, pitch] = held
        send(qs)

    op.send_q = send_turning  # type: ignore[method-assign]
    try:
        yield
    finally:
        del op.send_q


def grasp(op: Operator, side: str, plate: str, heading: float) -> tuple[int, int]:
    """Pregrasp above the rim, pause, go down, close, lift: returns (mp_end_step, subtask_term_step)."""
    T_plate = op.backend.object_pose(plate)
    op.reach(side, pinch(T_plate, side, heading, up=PRE_M))
    op.pause()
    mp_end = op.steps
    move(op, {side: pinch(T_plate, side, heading)}, speed_mps=0.04, check=False, straight=True)
    op.pause(0.3)
    op.gripper(side, 1.0, 1.0)
    if op.backend.held_object(side) != plate:
        raise OperatorError(f"the {side} hand did not get hold of {plate} (it holds {op.backend.held_object(side)})")
    op.world.attach(side, plate, T_inv(eef(op, side)) @ op.backend.object_pose(plate))
    move(op, {side: pinch(T_plate, side, heading, up=0.05)}, speed_mps=0.05, check=False, straight=True)
    op.pause(0.6)
    return mp_end, op.steps


def place(op: Operator, side: str, plate: str, onto: str, heading: float) -> tuple[int, int]:
    """Raise the held ``plate`` to its pre-place height just inside the shelf, beside the stack,
    slide it in over ``onto`` (pre-place), pause, lower it, open, retreat up, sideways out of the
    stack and back to the carry pose: returns (mp_end_step, subtask_term_step)."""
    T_eef_plate = T_inv(eef(op, side)) @ op.backend.object_pose(plate)
    # Level, at the heading it is held at, centred over ``onto`` 3 mm above its resting height: it is
    # let go of there and drops onto the stack (pressed onto it, it may jump when let go).
    T_goal = level(op.backend.object_pose(plate))
    T_goal[:3, 3] = op.backend.object_pose(onto)[:3, 3] + np.array([0.0, 0.0, STACK_DZ + 0.003])
    T_eef_goal = T_goal @ T_inv(T_eef_plate)
    T_carry = eef(op, side)
    T_pre = shifted(T_eef_goal, (0.0, 0.0, PRE_M))
    T_raised = in_base(op, op.q, (RAISED[0], SIGN[side] * RAISED[1], T_pre[2, 3]), T_eef_goal[:3, :3])
    move(op, {side: T_raised})
    move(op, {side: T_pre}, straight=True)
    op.pause()
    mp_end = op.steps
    move(op, {side: T_eef_goal}, speed_mps=0.03, check=False, straight=True)
    op.pause(0.4)
    op.gripper(side, -1.0, 0.8)
    op.world.detach(side, op.q)
    op.world.set_body_pose(plate, op.backend.object_pose(plate))
    move(op, {side: T_pre}, speed_mps=0.05, check=False, straight=True)
    move(op, {side: T_raised}, speed_mps=0.1)
    move(op, {side: T_carry})
    op.pause(0.5)
    return mp_end, op.steps


# ---------------------------------------------------------------------------------------- script
HEADING = math.pi / 2  # the countertop and the shelf both stand along the north wall
CARRY = (0.20, 0.32, 1.20)  # carry pose of the hands in the base frame: forward, |left|, height (m);
# the held plates are then 1.6 cm above the shelf board's top (1.115 m) should they poke into the shelf
RAISED = (0.27, 0.36)  # forward, |left| (m) in the base frame where a held plate is raised to its
# pre-place height before it slides in sideways over the stack: there it is just inside the shelf,
# clear of the stack in plan, and the arm reaches high (outboard of the shoulder)
BACK_M = 0.25  # the base turns this far back from furniture: its corners are 0.37 m from its centre
CARRY_TORSO = (0.15, -0.3, 0.15, 0.0)  # upright and tall: the hands reach from the chest to the shelf


def counter_stand(op: Operator, task: TaskSpec) -> np.ndarray:
    """q (base, torso, both arms) at both pregrasps from a base pose facing the countertop."""
    Ta, Tb = task.scene.body("plate_a").T_world_body, task.scene.body("plate_b").T_world_body
    mid = 0.5 * (Ta[:3, 3] + Tb[:3, 3])
    for dy in (0.50, 0.54, 0.46, 0.58):
        base = (float(mid[0]), float(mid[1] - dy), HEADING)
        q0 = op.spec.keyframe_q("untucked", base)
        pre = {"left": pinch(Tb, "left", HEADING, PRE_M), "right": pinch(Ta, "right", HEADING, PRE_M)}
        result = op.kin.solve_bimanual(pre["left"], pre["right"], q0, op.rng)
        if not result.success or op.world.in_collision(result.q):
            continue
        try:
            for side, T in (("left", Tb), ("right", Ta)):
                q = op.solve(side, pinch(T, side, HEADING), q_seed=result.q, check_collision=False)
                op.solve(side, pinch(T, side, HEADING, 0.05), q_seed=q, check_collision=False)
        except OperatorError:
            continue
        return result.q
    raise OperatorError("no standing pose in front of the countertop reaches both plates")


def back_off(op: Operator, distance: float = BACK_M) -> None:
    """Step straight back from the furniture (its corners would hit it if the base turned here)."""
    x, y, yaw = op.q[op.spec.group_indices("base")]
    op.drive(x - distance * math.cos(yaw), y - distance * math.sin(yaw), yaw)


def approach(op: Operator, base: np.ndarray, look_at: np.ndarray | None = None, distance: float = BACK_M) -> None:
    """Drive to ``distance`` in front of the base pose, turned already, face the furniture square
    with the torso, then go straight in."""
    x, y, yaw = base
    op.drive(x - distance * math.cos(yaw), y - distance * math.sin(yaw), yaw, look_at=look_at)
    q = op.q.copy()
    q[op.spec.group_indices("torso")[3]] = 0.0
    op.move_q(q)
    op.drive(x, y, yaw)


def shelf_stand(op: Operator, T_onto: np.ndarray, side: str) -> np.ndarray:
    """A base pose (x, y, yaw) facing the shelf with the plate at ``T_onto`` on ``side`` of the base,
    so that hand works at about shoulder width, from which it pre-places and places a plate on it
    with 2 cm to spare in reach all round (the arm is nearly stretched there)."""
    T_on = shifted(T_onto, (0.0, 0.0, STACK_DZ))
    f = np.array([math.cos(HEADING), math.sin(HEADING), 0.0])
    left = np.array([-f[1], f[0], 0.0])
    for lateral, forward in ((0.11, 0.47), (0.11, 0.45), (0.08, 0.47), (0.14, 0.47), (0.11, 0.49)):
        xy = T_onto[:3, 3] - forward * f - SIGN[side] * lateral * left
        base = np.array([xy[0], xy[1], HEADING])
        q0 = op.q.copy()
        q0[op.spec.group_indices("base")] = base
        try:
            q = goal_q(op, side, pinch(T_on, side, HEADING, PRE_M), q0, check=False)
            for d in (0.02 * f, -0.02 * f, 0.02 * left, -0.02 * left):
                goal_q(op, side, pinch(shifted(T_on, d), side, HEADING), q, check=False)
                goal_q(op, side, pinch(shifted(T_on, d), side, HEADING, PRE_M), q, check=False)
        except OperatorError:
            continue
        return base
    raise OperatorError(f"no standing pose in front of the shelf lets the {side} hand reach the stack")


def record(op: Operator, task: TaskSpec) -> list[dict[str, tuple[int, int]]]:
    torso_idx = op.spec.group_indices("torso")
    q_pre = counter_stand(op, task)
    mid = 0.5 * (task.scene.body("plate_a").T_world_body[:3, 3] + task.scene.body("plate_b").T_world_body[:3, 3])
    op.pause(0.6)
    approach(op, q_pre[:3], look_at=mid)
    op.retract("untucked", torso=False)

    # Phase 1: the right hand pinches plate_a (the torso takes the pose that serves both hands).
    q = op.q.copy()
    q[torso_idx] = q_pre[torso_idx]
    op.move_q(q)
    marks = [{"right": grasp(op, "right", "plate_a", HEADING)}]
    # Phase 2: the left hand pinches plate_b, torso still (the right hand holds plate_a).
    marks.append({"left": grasp(op, "left", "plate_b", HEADING)})

    # Retract: both plates raised and pulled in towards the chest while the torso straightens up,
    # kept level (the arms' canonical pose would tip them over).
    carry = {s: in_base(op, op.q, (CARRY[0], SIGN[s] * CARRY[1], CARRY[2]), eef(op, s)[:3, :3]) for s in SIDES}
    move(op, {s: shifted(eef(op, s), (0.0, 0.0, 0.04)) for s in SIDES}, speed_mps=0.06, straight=True)
    move(op, carry, torso=np.array(CARRY_TORSO))
    op.pause()

    # Drive to the shelf, eyes on plate_c, plates level; the stack will be left of the base.
    Tc = op.backend.object_pose("plate_c")
    base = shelf_stand(op, Tc, "left")
    with torso_turns_only(op):
        back_off(op)
        approach(op, base, look_at=Tc[:3, 3] + np.array([0.0, 0.0, 0.05]))
    op.pause()

    # Phase 3: the left hand puts plate_b on plate_c.
    marks.append({"left": place(op, "left", "plate_b", "plate_c", HEADING)})
    # Phase 4: a step to the left, and the right hand puts plate_a on plate_b.
    q_start_right = op.q.copy()
    op.drive(*shelf_stand(op, op.backend.object_pose("plate_b"), "right"))
    op.pause(0.4)
    marks.append({"right": place(op, "right", "plate_a", "plate_b", HEADING)})
    # Retract the right arm to its configuration at the start of its motion.
    q = op.q.copy()
    idx = op.spec.group_indices("right_arm")
    q[idx] = q_start_right[idx]
    op.move_q(q)
    op.pause()
    return marks
