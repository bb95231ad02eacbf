"""Operator script of clean_frying_pan: drive to the countertop looking at the pan, take the pan by
the end of its handle with the right hand and lift it a few cm, take the brush by the end of its
handle with the left hand, then scrub: the right hand raises the pan a little more and holds it while
the left hand sweeps the bristles over the pan floor in strokes that cover the dusty disc, and
lifts the brush out.

Workspace. Each R1 hand works on its own side only: at countertop height a hand nearer than about
0.15-0.2 m to the robot's midline needs the upper arm to swing in, into the chest (self-collision),
and straight-down grasps reach only ~0.5 m forward. So the layout is (see ``task.yaml``): the pan's
handle points to the robot's right, the right hand holds it near its end (0.28 m from the pan centre)
at the right shoulder's line, which puts the pan just left of the midline, within reach of the
left hand; the brush lies left of the pan pointing away from the robot; the torso crouches and
leans forward (:data:`WORK_TORSOS`) and keeps that posture for all the manipulation.

Grasps. Both are top grasps whose fingers close across the handle (the pan handle is 3 cm wide, the
brush handle 3.5 cm; the jaw opens 10 cm), pitched by :data:`PAN_PITCH` (:data:`BRUSH_PITCH`) from
straight down about that closing axis, leaning along the handle towards the pan (the bristles).

Phase marks (see ``tasks/clean_frying_pan/task.yaml``):

1. right: pregrasp above the handle -> grasped and lifted.
2. left: pregrasp above the brush -> grasped and lifted. The right arm only holds the pan here (its
   ``object_ref`` is the pan it holds): both its marks are the phase start, so it has no free-space
   motion to re-plan and no contact segment to replay; it keeps its joints and its grasp. (Marks
   equal to the left's would ask the generator to re-plan the right hand to a "pregrasp" of the pan
   it holds, and replay it in the frame of the pan that moves with it: circular.)
3. both, robot frame: the free-space segment raises the pan to its scrubbing height (right) and
   brings the brush over the pan (left); both arms share ``mp_end_step`` (brush just above the pan)
   and ``subtask_term_step`` (brush lifted out), so their relative motion is replayed together.

Scrub geometry. The bristle block (7 x 5 x 2.5 cm) sits under a handle whose underside is only
2.5 cm above the bristles' bottom, lower than the pan's rim (3.9 cm above its floor): a flat brush
cannot sweep the near half of the pan without its handle crossing the wall. The brush is tilted
:data:`TILT_DEG` (bristle end down) so the handle clears the rim; its lowest bristle edge is commanded
:data:`HOVER_M` (-3 mm) into the floor, so the bristles press on the pan and dust is wiped where they
do (:mod:`momagen.taskspec.dust`: contact force, motion along the floor, markers within
:data:`momagen.taskspec.dust.TOUCH_DISTANCE_M` of the pressing block). The strokes (four columns, to
and fro across the brush, in the frame of the pan as it is actually held) were laid out offline
against the pan's shapes and cover 15 of the 16 dust markers; if the operator still sees too much
dust (it tracks the markers itself) it goes over the columns once more.

Every motion while something is held is a task-space line with IK at each control step, arm only.
The assisted grasp lets the 0.8 kg pan droop about 4 deg about the handle; the scrub frame is taken
from the pan's actual pose, so the brush follows the pan's floor.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from momagen.authoring.operator import Operator, OperatorError
from momagen.taskspec.dust import Dust
from momagen.taskspec.task import TaskSpec
from momagen.world.geometry import T_inv, make_T, matrix_to_quat, rotation_angle, rpy_to_matrix, yaw_of

log = logging.getLogger(__name__)

PAN_SIDE, BRUSH_SIDE = "right", "left"
HEADING = math.pi / 2  # the countertop runs along the north wall; the robot faces north
PAN_PITCH = math.radians(60.0)  # grasp pitches from straight down, about the closing axis
BRUSH_PITCH = math.radians(75.0)
PAN_GRASP_X = 0.28  # grasp point on the pan handle, along the pan's +x from its centre, m
BRUSH_GRASP_X = -0.06  # grasp point on the brush handle (its -x end, away from the bristles), m
BRUSH_HANDLE_Z = 0.035  # height of the brush handle's middle over the brush bottom, m
PRE_GRASP_M = 0.08
PAN_LIFT_M = 0.04
PAN_RAISE = np.array([0.0, 0.0, 0.05])  # pan motion (world) into its scrubbing pose, m
BRUSH_LIFT_M = 0.08
BRUSH_OUT = np.array([0.0, 0.0, 0.08])  # brush out of the pan after the scrub (world), m
# Scrub, in the "scrub frame": the pan's floor frame turned so that x is the robot's forward and y
# its left. The brush points forward-right (heading HEADING_DEG), tilted TILT_DEG bristle end down,
# its lowest bristle edge HOVER_M above the floor. Each column: (c, s_from, s_to), c the edge's
# offset along the brush axis, s its offset across the brush (to the brush's left), m.
HEADING_DEG, TILT_DEG, HOVER_M = -60.0, 12.0, -0.003
COLUMNS = ((0.06, -0.06, 0.065), (0.02, -0.07, 0.07), (-0.03, -0.03, 0.025), (-0.04, -0.005, 0.01))
APPROACH_M = 0.06  # height of the brush above its first stroke before it goes in
STROKE_MPS = 0.08
STANDOFFS = (0.5, 0.48, 0.52)  # base centre behind the pan handle grasp, along the heading, m
LATERALS = (0.16, 0.15, 0.17)  # base centre to the left of the pan handle grasp, m
# Working postures of the torso (crouched, chest pitched forward 0.3 rad): the hands reach the
# counter's front strip and, held up over it, meet at the pan.
WORK_TORSOS = ((0.6, -0.8, 0.5, 0.0), (0.6, -0.9, 0.6, 0.0), (0.5, -0.7, 0.5, 0.0), (0.6, -0.8, 0.4, 0.0))


# ---------------------------------------------------------------------------------------- poses
def top_grasp(p: np.ndarray, lean: np.ndarray, pitch: float, flip: bool = False) -> np.ndarray:
    """Gripper (+x) pointing down, pitched by ``pitch`` towards the horizontal direction ``lean``,
    fingers closing (y) horizontally across ``lean``."""
    d = np.array([lean[0], lean[1], 0.0]) / math.hypot(lean[0], lean[1])
    x = math.sin(pitch) * d - math.cos(pitch) * np.array([0.0, 0.0, 1.0])
    y = np.cross([0.0, 0.0, 1.0], d) * (-1.0 if flip else 1.0)
    return make_T(p, R=np.column_stack([x, y, np.cross(x, y)]))


def lifted(T: np.ndarray, d: np.ndarray | float) -> np.ndarray:
    out = T.copy()
    out[:3, 3] += np.array([0.0, 0.0, d]) if np.isscalar(d) else d
    return out


class Scrub:
    """Brush poses over the pan floor, in the scrub frame of a pan pose."""

    def __init__(self, T_world_pan: np.ndarray, floor_z: float, robot_yaw: float) -> None:
        turn = rpy_to_matrix(0, 0, robot_yaw - yaw_of(T_world_pan))
        self.T_world_S = T_world_pan @ make_T([0.0, 0.0, floor_z], R=turn)
        h = math.radians(HEADING_DEG)
        self.a, self.b = np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])
        self.R = rpy_to_matrix(0, 0, h) @ rpy_to_matrix(0, math.radians(TILT_DEG), 0)

    def brush(self, c: float, s: float, up: float = 0.0) -> np.ndarray:
        """T_world_brush with the lowest bristle edge at (c, s), HOVER_M + ``up`` above the floor."""
        edge = c * self.a + s * self.b
        T_S_edge = make_T([edge[0], edge[1], HOVER_M + up], R=self.R)
        return self.T_world_S @ T_S_edge @ make_T([-0.08, 0.0, 0.0])

    def strokes(self) -> list[np.ndarray]:
        """T_world_brush waypoints of the whole scrub, after the descent to the first one."""
        out = []
        for c, s_from, s_to in COLUMNS:
            out += [self.brush(c, s) for s in (s_from, s_to, s_from, s_to)]
        return out


class Plan:
    """The grasps and the scrub of the scene's initial layout, and a stand that reaches them."""

    def __init__(self, op: Operator, task: TaskSpec, floor_z: float) -> None:
        pan, brush = task.scene.body("frying_pan"), task.scene.body("brush")
        self.pan0, self.brush0 = pan.T_world_body, brush.T_world_body
        handle = self.pan0 @ np.array([PAN_GRASP_X, 0.0, 0.7 * pan.params["depth"], 1.0])
        grip = self.brush0 @ np.array([BRUSH_GRASP_X, 0.0, BRUSH_HANDLE_Z, 1.0])
        self.pan_lean = self.pan0[:2, 3] - handle[:2]  # towards the pan
        self.brush_lean = self.brush0[:2, 0]  # towards the bristles
        self.handle, self.grip = handle[:3], grip[:3]
        self.op, self.floor_z = op, floor_z
        self.flips = {PAN_SIDE: False, BRUSH_SIDE: False}

    def pan_grasp(self, up: float = 0.0) -> np.ndarray:
        return lifted(top_grasp(self.handle, self.pan_lean, PAN_PITCH, self.flips[PAN_SIDE]), up)

    def brush_grasp(self, up: float = 0.0) -> np.ndarray:
        return lifted(top_grasp(self.grip, self.brush_lean, BRUSH_PITCH, self.flips[BRUSH_SIDE]), up)

    def nominal_scrub(self) -> tuple[Scrub, np.ndarray]:
        """The scrub of the nominal pan pose (lifted, raised) and the nominal eef-from-brush."""
        D = make_T(np.array([0.0, 0.0, PAN_LIFT_M]) + PAN_RAISE)
        return Scrub(D @ self.pan0, self.floor_z, HEADING), T_inv(self.brush_grasp()) @ self.brush0

    def _arm_path(self, side: str, Ts: list[np.ndarray], q: np.ndarray, free: tuple[int, ...] = ()) -> np.ndarray:
        """Arm-only IK along ``Ts`` seeded step by step; indices in ``free`` must be collision-free."""
        op = self.op
        for i, T in enumerate(Ts):
            result = op.kin.solve_arm(side, T, q, op.rng)
            if not result.success:
                raise OperatorError(f"{side} waypoint {i} unreachable: {result.reason}")
            if i in free and op.world.in_collision(result.q):
                raise OperatorError(f"{side} waypoint {i} in collision")
            q = result.q
        return q

    def _arm_goal(self, side: str, T: np.ndarray, q: np.ndarray, tries: int = 8) -> np.ndarray:
        """A collision-free arm-only IK solution for ``T`` near ``q`` (the arm's joints set in a copy)."""
        op, idx = self.op, self.op.spec.group_indices(f"{side}_arm")
        lo, hi = op.spec.limits(op.spec.joint_groups[f"{side}_arm"])
        for k in range(tries):
            seed = q.copy()
            if k:
                seed[idx] = np.clip(seed[idx] + op.rng.normal(0.0, 0.6, len(idx)), lo, hi)
            result = op.kin.solve_arm(side, T, seed, op.rng)
            if result.success and not op.world.in_collision(result.q):
                return result.q
        raise OperatorError(f"no collision-free {side} arm pose")

    def stand(self) -> np.ndarray:
        """q (base, working torso, both arms at their pregrasps) from which every scripted pose is
        reachable with the arms alone."""
        op, reasons = self.op, []
        f = np.array([math.cos(HEADING), math.sin(HEADING)])
        left = np.array([-f[1], f[0]])
        for standoff in STANDOFFS:
            for lateral in LATERALS:
                xy = self.handle[:2] - standoff * f + lateral * left
                if op.world.base_footprint_in_collision(xy[0], xy[1], HEADING):
                    continue
                for torso in WORK_TORSOS:
                    for flip_r in (False, True):
                        self.flips = {PAN_SIDE: flip_r, BRUSH_SIDE: False}
                        try:
                            return self._check_stand(xy, torso)
                        except OperatorError as exc:
                            reasons.append(str(exc))
        raise OperatorError(f"no stand in front of the countertop reaches the pan, the brush and the scrub "
                            f"({len(reasons)} tried; last: {reasons[-1] if reasons else '?'})")

    def _check_stand(self, xy: np.ndarray, torso: tuple[float, ...]) -> np.ndarray:
        op = self.op
        q = op.spec.keyframe_q("untucked", (xy[0], xy[1], HEADING))
        q[op.spec.group_indices("torso")] = torso
        if op.world.in_collision(q):
            raise OperatorError("the working posture collides")
        q = self._arm_goal(PAN_SIDE, self.pan_grasp(PRE_GRASP_M), q)
        q = self._arm_goal(BRUSH_SIDE, self.brush_grasp(PRE_GRASP_M), q)
        q_pre = q
        q = self._arm_path(PAN_SIDE, [self.pan_grasp(d) for d in np.linspace(PRE_GRASP_M, 0.0, 5)]
                           + [self.pan_grasp(PAN_LIFT_M), lifted(self.pan_grasp(PAN_LIFT_M), PAN_RAISE)], q)
        q = self._arm_path(BRUSH_SIDE, [self.brush_grasp(d) for d in np.linspace(PRE_GRASP_M, 0.0, 5)]
                           + [self.brush_grasp(BRUSH_LIFT_M)], q)
        scrub, T_eef_brush = self.nominal_scrub()
        to_eef = T_inv(T_eef_brush)
        c0, s0, _ = COLUMNS[0]
        Ts = [scrub.brush(c0, s0)] + scrub.strokes()
        T_over = scrub.brush(c0, s0, APPROACH_M) @ to_eef
        T_up = self.brush_grasp(BRUSH_LIFT_M)
        T_up[2, 3] = T_over[2, 3]
        q = self._arm_path(BRUSH_SIDE, [T_up], q, free=(0,))
        q = self._arm_goal(BRUSH_SIDE, T_over, q)
        self._arm_path(BRUSH_SIDE, [T @ to_eef for T in Ts] + [lifted(Ts[-1] @ to_eef, BRUSH_OUT)], q)
        return q_pre


# ---------------------------------------------------------------------------------------- motions
class Hands:
    """Straight task-space motions of one hand (its arm only; the torso keeps its working pose).

    Like :meth:`Operator.line` with a smooth time profile, an optional collision check of every
    configuration against the planning world, and a guard against IK branch jumps."""

    def __init__(self, op: Operator) -> None:
        self.op = op
        self.frames = {s: op.spec.arms[s].eef_frame for s in ("left", "right")}
        self.vmax = op.spec.velocity_limits()

    def eef(self, side: str, q: np.ndarray | None = None) -> np.ndarray:
        return self.op.kin.fk(self.op.q if q is None else q, self.frames[side])

    def move(self, side: str, T_goal: np.ndarray, speed_mps: float, check: bool = True, smooth: bool = True) -> None:
        """Move ``side``'s eef to ``T_goal`` along a straight line (slerped orientation); ``check``:
        every configuration collision-free in the planning world (free space)."""
        op = self.op
        T0 = self.eef(side)
        dist = float(np.linalg.norm(T_goal[:3, 3] - T0[:3, 3]))
        angle = rotation_angle(T0[:3, :3].T @ T_goal[:3, :3])
        n = max(2, int(math.ceil(max(dist / speed_mps, angle / 0.6) / op.dt * (1.4 if smooth else 1.0))))
        q0, q1 = matrix_to_quat(T0[:3, :3]), matrix_to_quat(T_goal[:3, :3])
        if float(np.dot(q0, q1)) < 0.0:
            q1 = -q1
        u = np.linspace(0.0, 1.0, n + 1)[1:]
        if smooth:
            u = 0.5 - 0.5 * np.cos(np.pi * u)
        q, path = op.q.copy(), []
        for s in u:
            quat = (1 - s) * q0 + s * q1
            T = make_T((1 - s) * T0[:3, 3] + s * T_goal[:3, 3], quat / np.linalg.norm(quat))
            result = op.kin.solve_arm(side, T, q, op.rng)
            if not result.success:
                raise OperatorError(f"the {side} hand cannot follow its path: {result.reason}")
            if check and op.world is not None and op.world.in_collision(result.q):
                report = op.world.check(result.q)
                pairs = report.self_pairs + report.scene_pairs + report.attached_pairs
                raise OperatorError(f"the {side} hand's path collides: " + ", ".join(f"{a}-{b}" for a, b in pairs[:4]))
            if np.any(np.abs(result.q - q) > 1.2 * self.vmax * op.dt):
                raise OperatorError(f"the {side} hand's path needs a joint jump (IK branch change)")
            q = result.q
            path.append(q)
        op.send_q(np.array(path))

    def to_q(self, side: str, q_goal: np.ndarray) -> None:
        """Joint-space move of ``side``'s arm to its joints in ``q_goal`` (free space)."""
        q = self.op.q.copy()
        idx = self.op.spec.group_indices(f"{side}_arm")
        q[idx] = q_goal[idx]
        self.op.move_q(q)


# ---------------------------------------------------------------------------------------- script
def record(op: Operator, task: TaskSpec) -> list[dict[str, tuple[int, int]]]:
    spec = task.success
    dust = Dust(task.scene.body(spec["object"]), task.scene.body(spec["tool"]), spec["count"], spec["radius_m"])
    floor_z = float(dust.state.positions_body[0, 2])
    outer = op.on_step

    def on_step() -> None:  # the operator watches the dust too (the task's checker is the judge)
        if outer:
            outer()
        touching = [(c.position, c.normal_force) for c in op.backend.contacts(body_a=spec["tool"], body_b=spec["object"])]
        dust.update(op.backend.object_pose(spec["object"]), op.backend.object_pose(spec["tool"]), touching)

    op.on_step = on_step
    plan = Plan(op, task, floor_z)
    hands = Hands(op)
    q_pre = plan.stand()
    look = plan.pan0[:3, 3] + np.array([0.0, 0.0, 0.03])

    # --------------------------------------------------------------- phase 1: right takes the pan
    op.pause(0.6)
    base = q_pre[op.spec.group_indices("base")]
    op.drive(base[0], base[1] - 0.35, HEADING, look_at=look)  # across the room, then up to the counter
    op.drive(*base, look_at=look)
    q = op.q.copy()  # lean into the working pose, right arm out to its pregrasp
    for group in ("torso", f"{PAN_SIDE}_arm"):
        q[op.spec.group_indices(group)] = q_pre[op.spec.group_indices(group)]
    op.move_q(q)
    op.pause()
    mp1 = op.steps
    hands.move(PAN_SIDE, plan.pan_grasp(), speed_mps=0.05, check=False, smooth=False)
    op.gripper(PAN_SIDE, 1.0, 1.0)
    if op.backend.held_object(PAN_SIDE) != "frying_pan":
        raise OperatorError("the right hand did not take the pan's handle")
    hands.move(PAN_SIDE, plan.pan_grasp(PAN_LIFT_M), speed_mps=0.04, check=False)
    op.pause(0.6)
    op.world.attach(PAN_SIDE, "frying_pan", T_inv(hands.eef(PAN_SIDE)) @ op.backend.object_pose("frying_pan"))
    term1 = op.steps

    # --------------------------------------------------------------- phase 2: left takes the brush
    hands.to_q(BRUSH_SIDE, q_pre)
    op.pause()
    mp2 = op.steps
    hands.move(BRUSH_SIDE, plan.brush_grasp(), speed_mps=0.05, check=False, smooth=False)
    op.gripper(BRUSH_SIDE, 1.0, 1.0)
    if op.backend.held_object(BRUSH_SIDE) != "brush":
        raise OperatorError("the left hand did not take the brush")
    hands.move(BRUSH_SIDE, plan.brush_grasp(BRUSH_LIFT_M), speed_mps=0.05, check=False)
    op.pause(0.4)
    T_eef_brush = T_inv(hands.eef(BRUSH_SIDE)) @ op.backend.object_pose("brush")
    op.world.attach(BRUSH_SIDE, "brush", T_eef_brush)
    term2 = op.steps

    # --------------------------------------------------------------- phase 3: coordinated scrub
    hands.move(PAN_SIDE, lifted(hands.eef(PAN_SIDE), PAN_RAISE), speed_mps=0.04)
    op.pause(0.5)
    scrub = Scrub(op.backend.object_pose("frying_pan"), floor_z, float(op.q[op.spec.group_indices("base")[2]]))
    to_eef = T_inv(T_eef_brush)
    c0, s0, _ = COLUMNS[0]
    T_over = scrub.brush(c0, s0, APPROACH_M) @ to_eef  # above the first stroke
    T_up = hands.eef(BRUSH_SIDE)  # first up, above the pan's rim
    T_up[2, 3] = T_over[2, 3]
    hands.move(BRUSH_SIDE, T_up, speed_mps=op.rng.uniform(0.08, 0.12))
    hands.move(BRUSH_SIDE, T_over, speed_mps=op.rng.uniform(0.1, 0.14))
    op.pause()
    mp3 = op.steps
    op.world.allow("brush", "frying_pan")  # the bristles work inside the pan from here on
    hands.move(BRUSH_SIDE, scrub.brush(c0, s0) @ to_eef, speed_mps=0.03, check=False)
    for T in scrub.strokes():
        hands.move(BRUSH_SIDE, T @ to_eef, speed_mps=STROKE_MPS, check=False)
    if dust.state.fraction_removed < spec["fraction"]:  # dust left: once more over the columns
        log.info("dust left after the strokes (%s): scrubbing again", dust.state.to_dict())
        for T in scrub.strokes():
            hands.move(BRUSH_SIDE, T @ to_eef, speed_mps=STROKE_MPS, check=False)
    op.pause(0.3)
    hands.move(BRUSH_SIDE, lifted(hands.eef(BRUSH_SIDE), BRUSH_OUT), speed_mps=0.05, check=False)
    op.pause(0.8)
    term3 = op.steps
    log.info("dust seen by the operator after the scrub: %s", dust.state.to_dict())
    return [{PAN_SIDE: (mp1, term1)},
            {BRUSH_SIDE: (mp2, term2), PAN_SIDE: (term1, term1)},
            {BRUSH_SIDE: (mp3, term3), PAN_SIDE: (mp3, term3)}]
