"""Operator script of put_dishes_away: drive to the countertop, pinch plate A's rim with the right
hand and plate B's rim with the left, pull both plates in (kept level), drive to the shelf looking
at plate C, put B on C with the left hand, then A on B with the right hand.

A plate is pinched from above: the gripper points straight down (eef +x = -z world), the jaw
straddles the rim wall at the rim's near side (towards the robot) and closes radially, so the
plate hangs level in front of the gripper. Every motion made while a plate is held is a
task-space interpolation that keeps the gripper pointing down (also while the torso moves, e.g.
when it aims the eyes during the drive), so the plates stay level throughout.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np

from momagen.geometry import T_inv, make_T, matrix_to_quat, quat_to_matrix
from momagen.operator import Operator, OperatorError
from momagen.task import TaskSpec

RIM_MID = 0.1095  # radius (m) of the middle of the plate's rim wall (0.104..0.115)
TIP_Z = 0.043  # fingertip height above the plate's bottom: 1 cm over the base disk, 1.2 cm down the rim
TIP_BEYOND_TCP = 0.02  # the fingertips are 2 cm beyond the eef frame origin
STACK_DZ = 0.033  # identical plates stack foot-on-base: foot height + base thickness
PHI = -math.pi / 2  # pinch the rim's south (near) side: the robot faces north at both pieces of furniture
SIDES = ("left", "right")


# ---------------------------------------------------------------------------------------- poses
def pinch(T_plate: np.ndarray, side: str, up: float = 0.0, phi: float = PHI) -> np.ndarray:
    """Eef pose pinching the rim of the plate at ``T_plate`` (level), ``up`` m above the grasp.

    The fingers close along eef y = the radial direction (flipped for the left hand, whose wrist
    prefers it), the gripper points down."""
    u = np.array([math.cos(phi), math.sin(phi), 0.0])
    x = np.array([0.0, 0.0, -1.0])
    y = -u if side == "left" else u
    R = np.stack([x, y, np.cross(x, y)], axis=1)
    p = T_plate[:3, 3] + RIM_MID * u + np.array([0.0, 0.0, TIP_Z + TIP_BEYOND_TCP + up])
    return make_T(p, R=R)


def level(T_plate: np.ndarray) -> np.ndarray:
    """The plate pose with its tilt removed (same position and heading)."""
    yaw = math.atan2(T_plate[1, 0], T_plate[0, 0])
    c, s = math.cos(yaw), math.sin(yaw)
    return make_T(T_plate[:3, 3], R=np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]))


def shifted(T: np.ndarray, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0) -> np.ndarray:
    out = T.copy()
    out[:3, 3] += (dx, dy, dz)
    return out


def T_base(q: np.ndarray, op: Operator) -> np.ndarray:
    x, y, yaw = q[op.spec.group_indices("base")]
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)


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
         check: bool = True, smooth: bool = True) -> None:
    """Move the eefs of ``targets`` (world poses) in straight lines, slerping their orientation,
    while the torso (optionally) ramps to ``torso``; the other arm keeps its world pose.

    IK runs every control step (arm-only, from the previous step), so a level gripper stays level;
    with ``check`` every step is collision-checked against the planning world (held plates
    included) and a collision raises."""
    speed = speed_mps if speed_mps is not None else op.rng.uniform(0.12, 0.18)
    torso_idx = op.spec.group_indices("torso")
    T0 = {s: eef(op, s) for s in SIDES}
    T1 = {s: targets.get(s, T0[s]) for s in SIDES}
    t0 = op.q[torso_idx].copy()
    t1 = t0 if torso is None else np.asarray(torso, float)
    dist = max(float(np.linalg.norm(T1[s][:3, 3] - T0[s][:3, 3])) for s in SIDES)
    angle = max(float(np.arccos(np.clip((np.trace(T0[s][:3, :3].T @ T1[s][:3, :3]) - 1) / 2, -1, 1))) for s in SIDES)
    torso_s = float(np.max(np.abs(t1 - t0) / (0.35 * op.spec.velocity_limits()[torso_idx])))
    n = max(3, int(math.ceil(max(dist / speed, angle / 0.6, torso_s) / op.dt)))
    profile = 0.5 - 0.5 * np.cos(np.linspace(0.0, math.pi, n + 1)[1:]) if smooth else np.linspace(0, 1, n + 1)[1:]
    q = op.q.copy()
    moving = [s for s in SIDES if s in targets or torso is not None]
    path = []
    for s in profile:
        q = q.copy()
        q[torso_idx] = (1 - s) * t0 + s * t1
        for side in moving:
            result = op.kin.solve_arm(side, _interp(T0[side], T1[side], s), q, op.rng)
            if not result.success:
                raise OperatorError(f"the {side} arm cannot follow the scripted motion: {result.reason}")
            q = result.q
        if check and op.world.in_collision(q):
            raise OperatorError(f"scripted motion in collision at s={s:.2f}: {_collision_text(op, q)}")
        path.append(q)
    op.send_q(np.array(path))


def grasp(op: Operator, side: str, plate: str) -> tuple[int, int]:
    """Pregrasp above the rim, pause, go down, close, lift: returns (mp_end_step, subtask_term_step)."""
    T_plate = op.backend.object_pose(plate)
    op.reach(side, pinch(T_plate, side, up=0.08))
    op.pause()
    mp_end = op.steps
    move(op, {side: pinch(T_plate, side)}, speed_mps=0.04, check=False)
    op.pause(0.3)
    op.gripper(side, 1.0, 1.0)
    if op.backend.held_object(side) != plate:
        raise OperatorError(f"the {side} hand did not get hold of {plate} (holds {op.backend.held_object(side)})")
    op.world.attach(side, plate, T_inv(eef(op, side)) @ op.backend.object_pose(plate))
    move(op, {side: pinch(T_plate, side, up=0.05)}, speed_mps=0.05, check=False)
    op.pause(0.6)
    return mp_end, op.steps


def place(op: Operator, side: str, plate: str, onto: str) -> tuple[int, int]:
    """Pre-place the held ``plate`` above ``onto``, lower, open, retreat up and out of the shelf."""
    T_eef_plate = T_inv(eef(op, side)) @ op.backend.object_pose(plate)
    # Level, with the heading it is held at, centred 3 mm above its resting height on ``onto``.
    T_goal = level(op.backend.object_pose(plate))
    T_goal[:3, 3] = op.backend.object_pose(onto)[:3, 3] + np.array([0.0, 0.0, STACK_DZ + 0.003])
    T_eef_goal = T_goal @ T_inv(T_eef_plate)
    move(op, {side: shifted(T_eef_goal, dy=-0.08, dz=0.07)})  # in front of and above the stack
    move(op, {side: shifted(T_eef_goal, dz=0.06)}, speed_mps=0.08)
    op.pause()
    mp_end = op.steps
    move(op, {side: T_eef_goal}, speed_mps=0.03, check=False)
    op.pause(0.4)
    op.gripper(side, -1.0, 0.8)
    op.world.detach(side, op.q)
    op.world.set_body_pose(plate, op.backend.object_pose(plate))
    move(op, {side: shifted(T_eef_goal, dz=0.06)}, speed_mps=0.05, check=False)
    move(op, {side: shifted(T_eef_goal, dy=-0.14, dz=0.08)}, speed_mps=0.08)
    op.pause(0.5)
    return mp_end, op.steps


@contextlib.contextmanager
def hands_level(op: Operator, sides: tuple[str, ...]):
    """While active, every joint path the operator sends keeps the eef poses of ``sides`` fixed in
    the base frame (the arms re-solved after the base and torso moved), so held plates stay level
    while the operator drives and aims the eyes with the torso."""
    T_base_eef = {s: T_inv(T_base(op.q, op)) @ eef(op, s) for s in sides}
    send = op.send_q

    def send_level(qs: np.ndarray) -> None:
        out, q_prev = [], op.q
        for q in np.atleast_2d(qs):
            q = np.array(q, dtype=float)
            for s in sides:
                idx = op.spec.group_indices(f"{s}_arm")
                q[idx] = q_prev[idx]
                result = op.kin.solve_arm(s, T_base(q, op) @ T_base_eef[s], q, op.rng)
                if not result.success:
                    raise OperatorError(f"the {s} arm cannot keep its plate level: {result.reason}")
                q = result.q
            out.append(q)
            q_prev = q
        send(np.array(out))

    op.send_q = send_level  # type: ignore[method-assign]
    try:
        yield
    finally:
        del op.send_q


# ---------------------------------------------------------------------------------------- script
def counter_stand(op: Operator, task: TaskSpec) -> tuple[np.ndarray, np.ndarray]:
    """A base pose facing the countertop from which both pregrasps and grasps are reachable with
    one torso pose: (q at both pregrasps, plate midpoint to look at)."""
    Ta, Tb = task.scene.body("plate_a").T_world_body, task.scene.body("plate_b").T_world_body
    mid = 0.5 * (Ta[:3, 3] + Tb[:3, 3])
    for dy in (0.68, 0.62, 0.74, 0.58):
        base = (float(mid[0]), float(mid[1] - dy), math.pi / 2)
        q0 = op.spec.keyframe_q("untucked", base)
        result = op.kin.solve_bimanual(pinch(Tb, "left", 0.08), pinch(Ta, "right", 0.08), q0, op.rng)
        if not result.success or op.world.in_collision(result.q):
            continue
        try:
            for side, T in (("left", Tb), ("right", Ta)):
                op.solve(side, pinch(T, side), q_seed=result.q, check_collision=False)
        except OperatorError:
            continue
        return result.q, mid
    raise OperatorError("no standing pose in front of the countertop reaches both plates")


def shelf_stand(op: Operator, task: TaskSpec) -> np.ndarray:
    Tc = task.scene.body("plate_c").T_world_body
    for dx, dy in ((0.12, 0.72), (0.12, 0.66), (0.0, 0.72), (0.2, 0.72), (0.12, 0.8)):
        base = (float(Tc[0, 3] + dx), float(Tc[1, 3] - dy), math.pi / 2)
        q0 = op.q.copy()
        q0[op.spec.group_indices("base")] = base
        try:
            for side, dz in (("left", STACK_DZ), ("right", 2 * STACK_DZ)):
                op.solve(side, pinch(shifted(Tc, dz=dz + 0.06), side), q_seed=q0, check_collision=False)
                op.solve(side, pinch(shifted(Tc, dz=dz), side), q_seed=q0, check_collision=False)
        except OperatorError:
            continue
        return np.array(base)
    raise OperatorError("no standing pose in front of the shelf reaches plate_c with both hands")


def record(op: Operator, task: TaskSpec) -> list[dict[str, tuple[int, int]]]:
    q_pre, mid = counter_stand(op, task)
    torso_idx = op.spec.group_indices("torso")
    op.pause(0.6)
    op.drive(*q_pre[:3], look_at=mid)
    op.retract("untucked", torso=False)

    # Phase 1: the right hand pinches plate_a (the torso takes the pose that serves both hands).
    q = op.q.copy()
    q[torso_idx] = q_pre[torso_idx]
    op.move_q(q)
    marks = [{"right": grasp(op, "right", "plate_a")}]

    # Phase 2: the left hand pinches plate_b, torso still (the right hand holds plate_a).
    marks.append({"left": grasp(op, "left", "plate_b")})

    # Retract: both plates pulled in towards the chest and raised, kept level, torso crouching
    # towards its canonical pose (the arms' canonical pose would tip the plates over).
    Tb = T_base(op.q, op)
    carry_torso = np.array(op.spec.keyframes["canonical"]["torso"])
    carry = {s: Tb @ make_T((0.36, 0.17 * (1 if s == "left" else -1), 1.02), R=(T_inv(Tb) @ eef(op, s))[:3, :3])
             for s in SIDES}
    move(op, {s: shifted(eef(op, s), dz=0.05) for s in SIDES}, speed_mps=0.08)
    move(op, carry, torso=carry_torso)
    op.pause()

    # Drive to the shelf, eyes on plate_c, plates level.
    Tc = op.backend.object_pose("plate_c")
    base = shelf_stand(op, task)
    with hands_level(op, SIDES):
        op.drive(*base, look_at=Tc[:3, 3] + np.array([0.0, 0.0, 0.05]))
    op.pause()

    # Phase 3: the left hand puts plate_b on plate_c; phase 4: the right hand puts plate_a on plate_b.
    marks.append({"left": place(op, "left", "plate_b", "plate_c")})
    q_start_right = op.q.copy()
    marks.append({"right": place(op, "right", "plate_a", "plate_b")})
    # Retract the right arm to where its motion started, then the left next to it.
    move(op, {"right": eef(op, "right", q_start_right)})
    op.pause()
    return marks
