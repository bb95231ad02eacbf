"""Operator script of clean_frying_pan: drive to the countertop looking at the pan, take the pan by
its handle with the right hand (top grasp) and lift it a few cm, take the brush by the end of its
handle with the left hand (top grasp), then scrub: the right hand presents the pan in front of the
robot and the left hand sweeps the bristles over the pan floor in forward/backward strokes, in
three columns that cover the dusty disc, and lifts the brush out.

Phase marks (see ``tasks/clean_frying_pan/task.yaml``):

1. right: pregrasp above the handle -> grasped and lifted.
2. left: pregrasp above the brush -> grasped and lifted. The right arm only holds the pan in this
   phase (its ``object_ref`` is the pan it holds), so its marks are the phase start for both steps:
   it has no free-space motion and no contact segment; it keeps its grasp.
3. both (robot frame): the free-space segment brings the pan to its scrubbing pose (right) and the
   brush above the pan (left); both arms share ``mp_end_step`` (the brush just above the pan) and
   ``subtask_term_step`` (the brush lifted out), so their relative motion is replayed together.

The scrub geometry: the bristle block (7 x 5 cm, 2.5 cm high) sits under a handle only 2.5 cm above
the bristles' bottom, lower than the pan's rim (3.9 cm above its floor), so a flat brush cannot reach
the near half of the pan without the handle crossing the wall. The brush is therefore tilted
(bristle end down) so the handle clears the rim; the lowest bristle edge hovers a few mm above the
floor, within the dust's touch distance (:data:`momagen.dust.TOUCH_DISTANCE_M`).
"""

from __future__ import annotations

import math

import numpy as np

from momagen.dust import Dust
from momagen.geometry import T_inv, make_T, rpy_to_matrix, yaw_of
from momagen.operator import Operator, OperatorError
from momagen.task import TaskSpec

PAN_SIDE, BRUSH_SIDE = "right", "left"
STAND_YAW = math.pi / 2  # the countertop runs along the north wall; the robot faces north
STAND_OFFSET = (-0.15, -0.75)  # base position relative to the pan centre (world x, y), m
PAN_GRASP_X = 0.25  # grasp point on the pan handle, along the pan's +x from its centre, m
BRUSH_GRASP_X = -0.045  # grasp point on the brush handle (its -x end, away from the bristles), m
PRE_GRASP_M = 0.10
PAN_LIFT_M = 0.04
PAN_PRESENT = np.array([-0.04, -0.07, 0.04])  # pan motion (world) into its scrubbing pose, m
BRUSH_LIFT_M = 0.08
# Scrub, in the "scrub frame": the pan's floor frame turned so that x is the robot's forward and y
# its left. The brush points to the robot's right (heading -90 deg), tilted TILT_DEG bristle end
# down; its lowest bristle edge moves HOVER_M above the floor. Each column: (c, s_from, s_to) with c
# the edge's offset along the brush axis and s its forward offset, m.
HEADING_DEG, TILT_DEG, HOVER_M = -90.0, 12.0, 0.006
COLUMNS = ((0.04, -0.07, 0.07), (-0.015, -0.045, 0.045), (-0.04, -0.008, 0.014))
APPROACH_M = 0.06  # height of the brush above its first stroke before it goes in
STROKE_MPS = 0.05


def top_grasp(p: np.ndarray, axis_yaw: float, flip: bool) -> np.ndarray:
    """Gripper pointing down (+x), fingers closing across a horizontal handle of heading ``axis_yaw``."""
    c, s = math.cos(axis_yaw), math.sin(axis_yaw)
    x = np.array([0.0, 0.0, -1.0])
    y = np.array([-s, c, 0.0]) * (-1.0 if flip else 1.0)
    return make_T(p, R=np.column_stack([x, y, np.cross(x, y)]))


def lifted(T: np.ndarray, d: np.ndarray | float) -> np.ndarray:
    out = T.copy()
    out[:3, 3] += np.array([0.0, 0.0, d]) if np.isscalar(d) else d
    return out


class Scrub:
    """Brush poses over the pan floor, in the scrub frame of the pan's current pose."""

    def __init__(self, T_world_pan: np.ndarray, floor_z: float, robot_yaw: float) -> None:
        self.T_world_S = T_world_pan @ make_T([0.0, 0.0, floor_z], R=rpy_to_matrix(0, 0, robot_yaw - yaw_of(T_world_pan)))
        h = math.radians(HEADING_DEG)
        self.a, self.b = np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])
        self.R = rpy_to_matrix(0, 0, h) @ rpy_to_matrix(0, math.radians(TILT_DEG), 0)

    def brush(self, c: float, s: float, up: float = 0.0) -> np.ndarray:
        """T_world_brush with the lowest bristle edge at (c, s), HOVER_M + ``up`` above the floor."""
        edge = c * self.a + s * self.b
        T_S_edge = make_T([edge[0], edge[1], HOVER_M + up], R=self.R)
        return self.T_world_S @ T_S_edge @ make_T([-0.08, 0.0, 0.0])


def record(op: Operator, task: TaskSpec) -> list[dict[str, tuple[int, int]]]:
    pan0 = task.scene.body("frying_pan").T_world_body
    brush0 = task.scene.body("brush").T_world_body
    pan_yaw, brush_yaw = yaw_of(pan0), yaw_of(brush0)
    look = pan0[:3, 3] + np.array([0.0, 0.0, 0.03])
    eef = {s: op.spec.arms[s].eef_frame for s in ("left", "right")}
    spec = task.success
    dust = Dust(task.scene.body(spec["object"]), task.scene.body(spec["tool"]), spec["count"], spec["radius_m"])
    floor_z = float(dust.state.positions_body[0, 2])
    outer = op.on_step

    def on_step() -> None:  # the operator watches the dust too (the checker is the judge)
        if outer:
            outer()
        dust.update(op.backend.object_pose("frying_pan"), op.backend.object_pose("brush"))

    op.on_step = on_step

    # --------------------------------------------------------------- phase 1: right takes the pan
    handle = pan0[:3, 3] + pan0[:3, :3] @ np.array([PAN_GRASP_X, 0.0, 0.7 * task.scene.body("frying_pan").params["depth"]])
    T_pan_grasp = top_grasp(handle, pan_yaw, flip=True)
    base = (pan0[0, 3] + STAND_OFFSET[0], pan0[1, 3] + STAND_OFFSET[1], STAND_YAW)
    op.pause(0.6)
    op.drive(*base, look_at=look)
    op.retract("untucked", sides=(PAN_SIDE,), torso=False)
    op.reach(PAN_SIDE, lifted(T_pan_grasp, PRE_GRASP_M), with_torso=True)
    op.pause()
    mp1 = op.steps
    op.line(PAN_SIDE, T_pan_grasp, speed_mps=0.05)
    op.gripper(PAN_SIDE, 1.0, 1.0)
    if op.backend.held_object(PAN_SIDE) != "frying_pan":
        raise OperatorError("the right hand did not take the pan's handle")
    op.line(PAN_SIDE, lifted(T_pan_grasp, PAN_LIFT_M), speed_mps=0.04)
    op.pause(0.6)
    op.world.attach(PAN_SIDE, "frying_pan", T_inv(op.kin.fk(op.q, eef[PAN_SIDE])) @ op.backend.object_pose("frying_pan"))
    term1 = op.steps

    # --------------------------------------------------------------- phase 2: left takes the brush
    grip = brush0[:3, 3] + brush0[:3, :3] @ np.array([BRUSH_GRASP_X, 0.0, 0.035])
    T_brush_grasp = top_grasp(grip, brush_yaw, flip=False)
    op.retract("untucked", sides=(BRUSH_SIDE,), torso=False)
    op.reach(BRUSH_SIDE, lifted(T_brush_grasp, PRE_GRASP_M))
    op.pause()
    mp2 = op.steps
    op.line(BRUSH_SIDE, T_brush_grasp, speed_mps=0.05)
    op.gripper(BRUSH_SIDE, 1.0, 1.0)
    if op.backend.held_object(BRUSH_SIDE) != "brush":
        raise OperatorError("the left hand did not take the brush")
    op.line(BRUSH_SIDE, lifted(T_brush_grasp, BRUSH_LIFT_M), speed_mps=0.05)
    op.pause(0.4)
    T_eef_brush = T_inv(op.kin.fk(op.q, eef[BRUSH_SIDE])) @ op.backend.object_pose("brush")
    op.world.attach(BRUSH_SIDE, "brush", T_eef_brush)
    term2 = op.steps

    # --------------------------------------------------------------- phase 3: coordinated scrub
    T_present = op.kin.fk(op.q, eef[PAN_SIDE])
    T_present[:3, 3] += PAN_PRESENT
    op.line(PAN_SIDE, T_present, speed_mps=0.05)
    op.pause(0.5)
    scrub = Scrub(op.backend.object_pose("frying_pan"), floor_z, op.q[op.spec.group_indices("base")[2]])
    to_eef = T_inv(T_eef_brush)
    c0, s0, _ = COLUMNS[0]
    op.reach(BRUSH_SIDE, scrub.brush(c0, s0, APPROACH_M) @ to_eef)
    op.pause()
    mp3 = op.steps
    op.world.allow("brush", "frying_pan")
    op.line(BRUSH_SIDE, scrub.brush(c0, s0) @ to_eef, speed_mps=0.03)
    for c, s_from, s_to in COLUMNS:
        op.line(BRUSH_SIDE, scrub.brush(c, s_from) @ to_eef, speed_mps=STROKE_MPS)
        for s in (s_to, s_from, s_to):
            op.line(BRUSH_SIDE, scrub.brush(c, s) @ to_eef, speed_mps=STROKE_MPS)
    op.pause(0.3)
    op.line(BRUSH_SIDE, lifted(op.kin.fk(op.q, eef[BRUSH_SIDE]), BRUSH_LIFT_M), speed_mps=0.04)
    op.pause(0.8)
    term3 = op.steps
    print(f"[clean_frying_pan] operator's dust count: {dust.state.to_dict()}")
    return [{PAN_SIDE: (mp1, term1)},
            {BRUSH_SIDE: (mp2, term2), PAN_SIDE: (term1, term1)},
            {BRUSH_SIDE: (mp3, term3), PAN_SIDE: (mp3, term3)}]
