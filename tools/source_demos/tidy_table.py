"""Operator script of tidy_table: take the teacup from the bar counter with the left hand, carry it
across the room and put it into the sink basin.

Grasp choice: a *top* grasp. The gripper's +x points straight down and the fingers close
horizontally around the teacup's body at mid-height. A side grasp cannot be used here: the sink
basin is 0.22 m deep, so a horizontal forearm at cup height would hit the rim long before the cup
reaches the basin floor; from above, the forearm comes in steeply over the rim.

The teacup's wall is a 10-sided ring of boxes, so its width depends on the closing direction:
0.092 m across two opposite flats, 0.097 m across corners, against a jaw that opens to 0.10 m.
The fingers therefore close across a pair of opposite flats (directions that are multiples of
36 deg in the cup frame) and, to stay clear of the handle on the cup's -x side, the pair 72 deg
from it (72/252 or 108/288 deg): each finger (0.026 m wide) then keeps >= 0.03 m from the handle.

The script, in the order a teleoperator would do it:

1. drive from the start to a standing pose east of the bar counter, looking at the cup;
2. untuck the left arm, reach the pregrasp 0.12 m above the cup, hesitate
   (phase 1 ``mp_end_step``);
3. go straight down, close, lift 0.13 m straight up, settle (phase 1 ``subtask_term_step``);
4. pull the arm in toward the canonical pose -- torso and right arm to canonical, the left hand
   close to its canonical position but still pointing down, so the cup stays upright;
5. back off the counter, drive across the room (about 5 m) looking at the basin;
6. reach the pre-place pose with the cup above the basin, hesitate (phase 2 ``mp_end_step``);
7. lower the cup to just above the basin floor, open, lift the open hand out of the sink
   (phase 2 ``subtask_term_step``), pause.

The planning world is told that the cup is in the hand from the grasp to the release
(``world.attach``), so free-space waypoints while carrying are checked with the cup too.
"""

from __future__ import annotations

import math

import numpy as np

from momagen.assets import body_surfaces
from momagen.geometry import T_inv, make_T, wrap_angle
from momagen.operator import Operator, OperatorError
from momagen.scripted import joint_ramp
from momagen.task import TaskSpec

SIDE = "left"
CUP = "teacup"
GRASP_Z = 0.04  # TCP height above the cup's bottom: fingertips 2 cm above the counter, palm 2.5 cm over the rim
PREGRASP_M = 0.12  # pregrasp height above the grasp
LIFT_M = 0.13
PLACE_CLEARANCE_M = 0.012  # cup bottom above the basin floor at release
OVER_RIM_M = 0.06  # cup bottom above the rim top at the pre-place pose
RETREAT_M = 0.26  # open hand straight up after the release
# Closing directions (deg, cup frame) across two opposite flats of the 10-sided wall, away from
# the handle (which points along the cup's -x).
CLOSE_DIRS_DEG = (72.0, 252.0, 108.0, 288.0)


def T_top(point: np.ndarray, close_yaw: float) -> np.ndarray:
    """Gripper pointing down (+x = -z world) with the fingers closing along world yaw ``close_yaw``."""
    x = np.array([0.0, 0.0, -1.0])
    y = np.array([math.cos(close_yaw), math.sin(close_yaw), 0.0])
    return make_T(np.asarray(point, float), R=np.column_stack([x, y, np.cross(x, y)]))


def yaw_of_T(T: np.ndarray) -> float:
    return math.atan2(T[1, 0], T[0, 0])


def base_xy(target_xy: np.ndarray, yaw: float, standoff: float, lateral: float) -> np.ndarray:
    """Base position from which ``target_xy`` is ``standoff`` ahead and ``lateral`` to the left."""
    R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    return np.asarray(target_xy[:2], float) - R @ np.array([standoff, lateral])


def scene_hits(op: Operator, q: np.ndarray, allowed: set[str]) -> list[tuple[str, str]]:
    """Colliding pairs at ``q`` other than those with an ``allowed`` body (the touched object)."""
    if op.world is None:
        return []
    rep = op.world.check(q)
    pairs = list(rep.self_pairs) + list(rep.scene_pairs) + list(rep.attached_pairs)
    return [p for p in pairs if not (set(p) & allowed)]


def line_path(op: Operator, q_start: np.ndarray, T_target: np.ndarray, steps: int = 12) -> list[np.ndarray] | None:
    """The arm-only IK solutions along the straight eef line from ``q_start`` to ``T_target`` (as
    :meth:`Operator.line` follows it, coarser), or None if it cannot be followed smoothly."""
    T0 = op.kin.fk(q_start, op.spec.arms[SIDE].eef_frame)
    q, out = q_start, []
    for s in np.linspace(0.0, 1.0, steps + 1)[1:]:
        T = T_target.copy()
        T[:3, 3] = (1 - s) * T0[:3, 3] + s * T_target[:3, 3]
        r = op.kin.solve_arm(SIDE, T, q, op.rng)
        if not r.success or np.abs(r.q - q).max() > 0.35:
            return None
        q = r.q
        out.append(q)
    return out


def reach_q(op: Operator, q_goal: np.ndarray, speed: float | None = None) -> None:
    """Like :meth:`Operator.reach` to an already solved (and checked) configuration: two strokes."""
    q_goal = np.array(q_goal, float)
    base = op.spec.group_indices("base")
    if np.abs(q_goal[base[:2]] - op.q[base[:2]]).max() > 0.05 or abs(wrap_angle(q_goal[base[2]] - op.q[base[2]])) > 0.05:
        raise OperatorError("reach_q: the base is not where the waypoint was solved for")
    q_goal[base] = op.q[base]  # same heading, same branch of the angle (no half turn on the via point)
    via = 0.5 * (op.q + q_goal)
    idx = op.spec.group_indices(f"{SIDE}_arm")
    via[idx] += op.rng.normal(0.0, 5 * op.style.joint_noise_rad, len(idx))
    if op.world is None or not op.world.in_collision(via):
        op.move_q(via, speed)
    op.move_q(q_goal, speed)


def grasp_plan(op: Operator, cup_T: np.ndarray, yaw: float):
    """A standing pose, closing direction and the pregrasp configuration for the top grasp."""
    grasp_pt = cup_T[:3, 3] + np.array([0.0, 0.0, GRASP_Z])
    cup_yaw = yaw_of_T(cup_T)
    reasons = []
    for standoff in (0.6, 0.62, 0.58, 0.65, 0.55):
        for lateral in (0.25, 0.22, 0.28, 0.2):
            xy = base_xy(grasp_pt, yaw, standoff, lateral)
            if op.world is not None and op.world.base_footprint_in_collision(xy[0], xy[1], yaw):
                reasons.append(f"base at {xy.round(2)} collides")
                continue
            q = op.spec.keyframe_q("untucked", (xy[0], xy[1], yaw))
            for a in CLOSE_DIRS_DEG:
                close = cup_yaw + math.radians(a)
                for _ in range(4):
                    try:
                        q_pre = op.solve(SIDE, T_top(grasp_pt + [0, 0, PREGRASP_M], close), with_torso=True,
                                         q_seed=q)
                    except OperatorError as e:
                        reasons.append(str(e))
                        break
                    down = line_path(op, q_pre, T_top(grasp_pt, close))
                    up = down and line_path(op, down[-1], T_top(grasp_pt + [0, 0, LIFT_M], close))
                    hits = scene_hits(op, down[-1], {CUP}) if down else []
                    if down and up and not hits:
                        return q_pre, close, grasp_pt
                    reasons.append(f"grasp hits {hits}" if hits else "the straight descent/lift cannot be followed")
                    q = op._jitter(q_pre, SIDE, True)
    raise OperatorError("no standing pose at the bar counter reaches the teacup from above: "
                        + (reasons[-1] if reasons else "?"))


def carry_pose(op: Operator, close_rel: float) -> np.ndarray:
    """Torso and right arm canonical, the left hand pulled in front of the chest, still pointing
    down so the cup stays upright (the canonical wrist would tip it on its side)."""
    q_can = op.q.copy()
    can = op.spec.keyframe_q("canonical", tuple(op.q[:3]))
    for g in ("torso", "left_arm", "right_arm"):
        idx = op.spec.group_indices(g)
        q_can[idx] = can[idx]
    c, s = math.cos(op.q[2]), math.sin(op.q[2])
    T_base = np.eye(4)
    T_base[:2, :2] = [[c, -s], [s, c]]
    T_base[:2, 3] = op.q[:2]
    last = None
    # eef positions in the base frame (canonical eef: 0.25 ahead, 0.23 left, 1.22 up)
    for p_base in ((0.32, 0.26, 0.92), (0.3, 0.25, 0.9), (0.36, 0.28, 0.96), (0.4, 0.25, 1.0)):
        p = T_base @ np.array([*p_base, 1.0])
        try:
            q = op.solve(SIDE, T_top(p[:3], op.q[2] + close_rel), q_seed=q_can)
        except OperatorError as e:
            last = e
            continue
        path = joint_ramp(op.spec, op.q, q, op.dt, speed=0.5)
        hit = next((scene_hits(op, qq, set()) for qq in path[::3] if scene_hits(op, qq, set())), None)
        if hit:
            last = OperatorError(f"pulling the cup in hits {hit[:3]}")
            continue
        return q
    raise OperatorError(f"no upright carrying pose near the canonical one: {last}")


def place_plan(op: Operator, basin_T: np.ndarray, half: tuple[float, float], T_eef_cup: np.ndarray,
               close_rel: float, q_carry: np.ndarray):
    """Stand pose south of the sink, pre-place and place eef poses with the cup over the basin."""
    yaw = math.atan2(basin_T[1, 0], basin_T[0, 0]) + math.pi / 2  # face the sink (its -y side is open)
    rim_z = basin_T[2, 3] + 0.22
    floor_z = basin_T[2, 3]
    cup_below_eef = -T_eef_cup[0, 3]  # eef +x points down: the cup origin is this far below the TCP along z
    cup_off_xy = None
    reasons = []
    # Aim the cup in the near half of the basin (towards the robot), a little toward the left arm.
    for fwd, left in ((-0.05, 0.0), (-0.07, 0.03), (-0.03, -0.03), (0.0, 0.0), (-0.08, -0.03)):
        cup_xy = (basin_T @ np.array([-left, fwd, 0.0, 1.0]))[:2]
        for standoff in (0.62, 0.66, 0.58, 0.7, 0.55):
            for lateral in (0.22, 0.25, 0.18, 0.28):
                xy = base_xy(cup_xy, yaw, standoff, lateral)
                if op.world is not None and op.world.base_footprint_in_collision(xy[0], xy[1], yaw):
                    reasons.append("base footprint collides")
                    continue
                close = yaw + close_rel
                R = T_top(np.zeros(3), close)[:3, :3]
                cup_off_xy = (R @ T_eef_cup[:3, 3])[:2]  # cup origin relative to the TCP in world xy
                tcp_xy = cup_xy - cup_off_xy
                z_place = floor_z + PLACE_CLEARANCE_M + cup_below_eef
                z_pre = rim_z + OVER_RIM_M + cup_below_eef
                T_pre = T_top(np.r_[tcp_xy, z_pre], close)
                T_place = T_top(np.r_[tcp_xy, z_place], close)
                seed = q_carry.copy()
                seed[:3] = [xy[0], xy[1], yaw]
                untucked = op.spec.keyframe_q("untucked", (xy[0], xy[1], yaw))
                seed[op.spec.group_indices("torso")] = untucked[op.spec.group_indices("torso")]
                for _ in range(3):
                    try:
                        q_pre = op.solve(SIDE, T_pre, with_torso=True, q_seed=seed)
                    except OperatorError as e:
                        reasons.append(str(e))
                        break
                    # the straight descent must be followable and clear of the rim all the way down
                    down = line_path(op, q_pre, T_place)
                    hits = [h for qq in (down or []) for h in scene_hits(op, qq, set())]
                    if down and not hits:
                        retreat = T_place @ make_T(np.array([-RETREAT_M, 0.0, 0.0]))
                        if line_path(op, down[-1], retreat):
                            return (xy[0], xy[1], yaw), q_pre, T_pre, T_place, np.r_[cup_xy, floor_z + 0.05]
                    reasons.append(f"descent hits {sorted(set(hits))[:3]}" if hits else "descent not followable")
                    seed = op._jitter(q_pre, SIDE, True)
    raise OperatorError("no standing pose in front of the sink lowers the cup into the basin: "
                        + (reasons[-1] if reasons else "?"))


def record(op: Operator, task: TaskSpec) -> list[dict[str, tuple[int, int]]]:
    eef = op.spec.arms[SIDE].eef_frame
    cup_T = op.backend.object_pose(CUP)
    yaw_counter = math.pi  # the bar counter's free (east) side faces the room
    q_pre, close, grasp_pt = grasp_plan(op, cup_T, yaw_counter)
    close_rel = close - yaw_counter  # closing direction relative to the robot's heading

    # --- phase 1: to the bar counter, grasp and lift
    op.pause(0.7)
    op.drive(*q_pre[:3], look_at=cup_T[:3, 3] + np.array([0.0, 0.0, 0.04]))
    op.retract("untucked", sides=(SIDE,), torso=False)
    reach_q(op, q_pre)
    op.pause()
    mp_end_1 = op.steps
    op.line(SIDE, T_top(grasp_pt, close), speed_mps=0.04)
    op.pause(0.3)
    op.gripper(SIDE, 1.0, 1.0)
    if op.backend.held_object(SIDE) != CUP:
        raise OperatorError(f"the {SIDE} gripper did not get hold of the teacup")
    op.line(SIDE, T_top(grasp_pt + [0, 0, LIFT_M], close), speed_mps=0.06)
    op.pause(0.6)
    term_1 = op.steps

    T_eef_cup = T_inv(op.kin.fk(op.q, eef)) @ op.backend.object_pose(CUP)
    if op.world is not None:
        op.world.attach(SIDE, CUP, T_eef_cup)

    # --- phase 2: pull in, cross the room, put the cup into the basin
    # back off the counter with the cup held up, then pull it in
    back = base_xy(op.q[:2], yaw_counter, 0.3, 0.0)
    op.drive(back[0], back[1], yaw_counter)
    q_carry = carry_pose(op, close_rel)
    op.move_q(q_carry)
    op.pause()
    sink = task.scene.body("sink")
    surf = body_surfaces(sink)["basin"]
    basin_T = op.backend.object_pose("sink") @ surf.T_body_surface
    stand, q_pre_place, T_pre, T_place, look = place_plan(op, basin_T, surf.half_extents, T_eef_cup, close_rel,
                                                          op.q)
    op.drive(*stand, look_at=look)
    reach_q(op, q_pre_place)
    op.pause()
    mp_end_2 = op.steps
    op.line(SIDE, T_place, speed_mps=0.05)
    op.pause(0.4)
    op.gripper(SIDE, -1.0, 1.0)
    if op.world is not None:
        op.world.detach(SIDE, op.q)
    op.line(SIDE, T_place @ make_T(np.array([-RETREAT_M, 0.0, 0.0])), speed_mps=0.07)
    op.pause(0.5)
    term_2 = op.steps
    op.pause(1.0)
    return [{SIDE: (mp_end_1, term_1)}, {SIDE: (mp_end_2, term_2)}]
