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
4. back off the counter and pull the arm in toward the canonical pose -- torso and right arm to
   canonical, the left hand close to its canonical position but still pointing down, so the cup
   stays upright (the canonical wrist would tip it on its side);
5. turn toward the sink and drive across the room (about 5 m) a little slower than usual, eyes
   on the basin (:meth:`Operator.drive` with ``look_at``), keeping the cup level (:class:`Steady`);
6. reach the pre-place pose with the cup above the basin, hesitate (phase 2 ``mp_end_step``);
7. lower the cup to just above the basin floor, open, lift the open hand out of the sink
   (phase 2 ``subtask_term_step``), pause.

The planning world is told that the cup is in the hand from the grasp to the release
(``world.attach``), so free-space waypoints while carrying are checked with the cup too. Standing
poses are chosen so that the base clears the furniture also where the operator's overshoot and
final turn take it. Contact segments (the descent/lift at the counter, the descent into the basin
and the retreat) are arm-only straight lines, checked before the run to be followable.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from momagen.authoring.operator import Operator, OperatorError
from momagen.planning.motion import joint_ramp
from momagen.taskspec.task import TaskSpec
from momagen.world.assets import body_surfaces
from momagen.world.geometry import T_inv, make_T, wrap_angle

SIDE = "left"
CUP = "teacup"
GRASP_Z = 0.04  # TCP height above the cup's bottom: fingertips 2 cm above the counter, palm 2.5 cm over the rim
PREGRASP_M = 0.12  # pregrasp height above the grasp
LIFT_M = 0.13
PLACE_CLEARANCE_M = 0.012  # cup bottom above the basin floor at release
OVER_RIM_M = 0.06  # cup bottom above the rim top at the pre-place pose
RETREAT_M = 0.26  # open hand straight up after the release
# While the cup is held, torso_joint2 (the knee) is kept at or below this: in PyBullet, with the
# assisted-grasp constraint on, a nearly straight knee (> about -0.15 rad) can run away to its limit.
KNEE_MAX = -0.4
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


def T_world_base(q: np.ndarray) -> np.ndarray:
    """The base frame (on the floor, heading along +x) of configuration ``q``."""
    c, s = math.cos(q[2]), math.sin(q[2])
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = q[:2]
    return T


def jittered(op: Operator, q: np.ndarray, with_torso: bool = True, sigma: float = 0.4) -> np.ndarray:
    """Another IK seed near ``q``: the left arm (and the torso) moved at random within the limits."""
    out = np.array(q, float)
    for g in (f"{SIDE}_arm",) + (("torso",) if with_torso else ()):
        idx = op.spec.group_indices(g)
        lo, hi = op.spec.limits(op.spec.joint_groups[g])
        out[idx] = np.clip(out[idx] + op.rng.normal(0.0, sigma, len(idx)), lo, hi)
    return out


def base_xy(target_xy: np.ndarray, yaw: float, standoff: float, lateral: float) -> np.ndarray:
    """Base position from which ``target_xy`` is ``standoff`` ahead and ``lateral`` to the left."""
    R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    return np.asarray(target_xy[:2], float) - R @ np.array([standoff, lateral])


def base_clear(op: Operator, xy: np.ndarray, yaw: float, approach_from: np.ndarray, overshoot: float = 0.08) -> bool:
    """The base can arrive at (``xy``, ``yaw``) the way :meth:`Operator.drive` gets there from
    ``approach_from``: heading along the approach, overshooting up to ``overshoot`` m, then going
    back while turning to ``yaw``."""
    if op.world is None:
        return True
    xy = np.asarray(xy, float)
    d = xy - np.asarray(approach_from, float)[:2]
    dist = float(np.linalg.norm(d))
    heading = math.atan2(d[1], d[0]) if dist > 0.3 else yaw
    over = xy + (overshoot * d / dist if dist > 0.3 else 0.0)
    turn = wrap_angle(yaw - heading)
    return not any(op.world.base_footprint_in_collision(*((1 - s) * over + s * xy), heading + s * turn)
                   for s in np.linspace(0.0, 1.0, 6))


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
            if not base_clear(op, xy, yaw, op.q[:2]):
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
                    q = jittered(op, q_pre)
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
    T_base = T_world_base(op.q)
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


def leveled(T: np.ndarray) -> np.ndarray:
    """``T`` turned by the smallest rotation that points its +x straight down (a top grasp held
    level), keeping its position and its heading."""
    x, down = T[:3, 0], np.array([0.0, 0.0, -1.0])
    axis = np.cross(x, down)
    s, c = float(np.linalg.norm(axis)), float(np.dot(x, down))
    if s < 1e-9:
        return T.copy()
    k = axis / s
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    out = T.copy()
    out[:3, :3] = (np.eye(3) + s * K + (1.0 - c) * K @ K) @ T[:3, :3]
    return out


class Steady:
    """While active, what the operator sends is steadied the way a person moves with a full cup:

    * ``smooth_torso``: the torso commands of ``Operator.drive``'s look-at are low-passed (time
      constant ~0.13 s). Its per-step look-at solves can alternate between neighbouring solutions
      when the target is far to the side, which shakes the torso (and a held cup) at the control
      rate; in PyBullet that shaking can make a squeezing finger lose the cup's thin wall for a
      physics step and shoot through it.
    * ``level``: the left wrist is re-solved every step so the teacup stays upright where the
      commanded motion would tip it (the look-at moves only the torso, which tips the hand with
      the chest by up to 30 degrees; joint ramps tilt it on the way). The hand keeps the commanded
      position and heading; only the tilt is taken out. The knee is kept bent (``KNEE_MAX``).
      A step whose solution fails, jumps or adds a collision keeps the previous arm joints while
      driving (``smooth_torso``) and the commanded ones otherwise.
    """

    ALPHA = 0.25  # share of the remaining torso error taken per control step

    def __init__(self, op: Operator, level: bool = False, smooth_torso: bool = False) -> None:
        self.op, self.level, self.smooth = op, level, smooth_torso
        self.arm = op.spec.group_indices(f"{SIDE}_arm")
        self.torso = op.spec.group_indices("torso")
        self.eef = op.spec.arms[SIDE].eef_frame
        self.kept = self.failed = 0

    def __enter__(self) -> Steady:
        self._send = self.op.send_q
        self.op.send_q = self._steady  # type: ignore[method-assign]
        return self

    def __exit__(self, *exc) -> None:
        self.op.send_q = self._send  # type: ignore[method-assign]

    def _pairs(self, q: np.ndarray) -> set:
        rep = self.op.world.check(q)
        return set(rep.self_pairs) | set(rep.scene_pairs) | set(rep.attached_pairs)

    def _steady(self, qs: np.ndarray) -> None:
        op = self.op
        for q in np.atleast_2d(qs):
            q = np.array(q, float)
            if self.smooth:
                q[self.torso] = op.q[self.torso] + self.ALPHA * (q[self.torso] - op.q[self.torso])
            if self.level:
                q[self.torso[1]] = min(q[self.torso[1]], max(KNEE_MAX, op.q[self.torso[1]]))
                seed = q.copy()
                seed[self.arm] = op.q[self.arm]
                r = op.kin.solve_arm(SIDE, leveled(op.kin.fk(q, self.eef)), seed, op.rng)
                ok = r.success and np.abs(r.q[self.arm] - seed[self.arm]).max() < 0.15
                if ok and op.world is not None and op.world.in_collision(r.q):
                    ok = self._pairs(r.q) <= self._pairs(q)  # only pairs the commanded motion has anyway
                if ok:
                    q, self.kept = r.q, self.kept + 1
                else:
                    self.failed += 1
                    if self.smooth:
                        q = seed
            self._send(q[None])


def place_plan(op: Operator, basin_T: np.ndarray, T_eef_cup: np.ndarray, close_rel: float):
    """Stand pose south of the sink and the pre-place / place eef poses with the cup over the basin.

    Solved bottom-up: the place pose (cup just above the basin floor) with arm and torso, then the
    straight rise of the arm alone to the pre-place pose above the rim; the arm-only descent from
    there must be collision-free all the way down (the forearm comes in steeply over the rim)."""
    yaw = math.atan2(basin_T[1, 0], basin_T[0, 0]) + math.pi / 2  # face the sink from its open -y side
    floor_z = basin_T[2, 3]
    rim_z = floor_z + 0.22
    reasons = []
    # aim the cup in the near half of the basin (towards the robot), a little toward the left arm
    for fwd, left in ((-0.05, 0.0), (-0.07, 0.03), (-0.03, -0.03), (0.0, 0.0), (-0.08, -0.03)):
        cup_xy = (basin_T @ np.array([-left, fwd, 0.0, 1.0]))[:2]
        for standoff in (0.62, 0.66, 0.7, 0.58):
            for lateral in (0.25, 0.22, 0.18, 0.28):
                xy = base_xy(cup_xy, yaw, standoff, lateral)
                if not base_clear(op, xy, yaw, op.q[:2]):
                    reasons.append("base footprint collides")
                    continue
                close = yaw + close_rel
                R = T_top(np.zeros(3), close)[:3, :3]
                cup_off = R @ T_eef_cup[:3, 3]  # cup origin relative to the TCP, world axes
                tcp_xy = cup_xy - cup_off[:2]
                T_place = T_top(np.r_[tcp_xy, floor_z + PLACE_CLEARANCE_M - cup_off[2]], close)
                T_pre = T_top(np.r_[tcp_xy, rim_z + OVER_RIM_M - cup_off[2]], close)
                seeds = []
                for torso in ((0.4, -0.8, 0.4, 0.0), (0.6, -1.2, 0.6, 0.0), (0.5, -1.0, 0.6, -0.3)):
                    seed = op.spec.keyframe_q("untucked", (xy[0], xy[1], yaw))
                    seed[op.spec.group_indices("torso")] = torso
                    seed[op.spec.group_indices("right_arm")] = op.q[op.spec.group_indices("right_arm")]
                    seeds += [seed, jittered(op, seed)]
                for seed in seeds:
                    r = op.kin.solve_arm_torso(SIDE, T_place, seed, op.rng)
                    if not r.success:
                        reasons.append(r.reason)
                        continue
                    if scene_hits(op, r.q, set()):
                        reasons.append(f"place pose hits {scene_hits(op, r.q, set())[:3]}")
                        continue
                    if r.q[op.spec.group_indices("torso")[1]] > KNEE_MAX:
                        reasons.append("place pose with a straight knee")
                        continue
                    up = line_path(op, r.q, T_pre)
                    if not up:
                        reasons.append("cannot rise from the place pose to the pre-place pose")
                        continue
                    q_pre = up[-1]
                    down = line_path(op, q_pre, T_place)
                    hits = [h for qq in up + (down or []) for h in scene_hits(op, qq, set())]
                    if not down or hits:
                        reasons.append(f"descent hits {sorted(set(hits))[:3]}" if hits else "descent not followable")
                        continue
                    retreat = T_place @ make_T(np.array([-RETREAT_M, 0.0, 0.0]))
                    if not line_path(op, down[-1], retreat):
                        reasons.append("cannot lift the hand out after the release")
                        continue
                    look = np.r_[cup_xy, rim_z]
                    return q_pre, T_pre, T_place, look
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
    with Steady(op, smooth_torso=True):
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
    with Steady(op, level=True):
        op.move_q(q_carry)
    op.pause()
    sink = task.scene.body("sink")
    surf = body_surfaces(sink)["basin"]
    basin_T = op.backend.object_pose("sink") @ surf.T_body_surface
    q_pre_place, T_pre, T_place, look = place_plan(op, basin_T, T_eef_cup, close_rel)
    # carrying a full cup: turn toward the sink first (it is behind), then walk there a little
    # slower than usual, eyes on the basin
    d = q_pre_place[:2] - op.q[:2]
    walk = op.style
    op.style = replace(walk, drive_speed=(0.3, 0.4))
    with Steady(op, level=True, smooth_torso=True):
        op.drive(op.q[0], op.q[1], math.atan2(d[1], d[0]))
        op.drive(*q_pre_place[:3], look_at=look)
    op.style = walk
    with Steady(op, level=True):
        reach_q(op, q_pre_place)
    op.move_q(q_pre_place, speed=0.3)  # the last few mm to the checked pre-place configuration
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
