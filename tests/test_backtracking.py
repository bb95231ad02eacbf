"""Backtracking across subtasks (issue 4): a built tidy_table scene in which the first base pose of
phase 0 makes phase 1 impossible, solved with backtracking and not without.

The scene: the teacup stands on the bar counter 0.3 m from its north end, and two cupboards flank
the floor behind the place where the source operator stood to pick it (the source-relative base
pose, which the search tries first); the robot starts 1.2 m in front of that slot, facing it, so
that it drives in on a straight line. Below 0.9 m they leave a 0.52 m slot for the 0.50 m base;
above, a 0.80 m gap. Measured in that standing frame with the planning world's collision geometry,
the robot is 0.25 m either side of its axis below 0.9 m in each of these poses, and above 0.9 m:
left 0.32 m / right 0.28 m (0.60 m) in the source's phase-0 driving pose (arms tucked), left 0.34 m /
right 0.58 m (0.91 m) in the source's phase-1 carry pose (torso turned right, right arm out), and
left 0.61 m / right 0.30 m with the teacup held where the pick leaves it. So the robot drives in
with its arms tucked and picks the teacup, but holding it in its carry pose (or as it is) it cannot
get out: the slot forbids turning or sidestepping, and both ways of carrying are wider than the
upper gap (a 20 s RRTConnect finds no way out either). From beyond the counter's north end, the
teacup can be picked as well and the robot drives on to the sink.

With one plan per phase (no backtracking) the attempt fails in phase 1 (base_plan); with a few,
the search backs up into phase 0 and picks the teacup from another base pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from momagen.io.demos import Demo, load_demo
from momagen.planning import motion
from momagen.planning.collision import CollisionWorld
from momagen.planning.kinematics import Kinematics
from momagen.sim_backends import make_backend
from momagen.tamp import source
from momagen.tamp.config import GenerationConfig, load_config
from momagen.tamp.generator import Attempt, AttemptResult
from momagen.tamp.methods import get_method
from momagen.taskspec.task import TaskSpec, load_task
from momagen.world.assets import build_body
from momagen.world.geometry import T_from_xyyaw, T_inv
from momagen.world.scene import SceneSpec

SEED = 1
CUP_Y_M = 0.0  # the teacup's y on the bar counter (its default is -0.3; the counter ends at y = 0.3)
# The cupboards' lower part leaves 1 cm either side of the 0.50 m base up to 0.9 m, where only the
# base is that wide: the robot can neither turn nor sidestep there, and the footprint test rejects
# most other bases in the slot (the search also tries three ~5 cm / 0.1 rad perturbations of the
# source-relative pose before sampled ones), so the plan budget goes to poses elsewhere.
SLOT_HALF_M = 0.26
SLOT_HEIGHT_M = 0.9
GAP_HALF_M = 0.40  # above 0.9 m: the tucked arms fit (0.32 m), the carry pose (0.58 m) does not
CUPBOARD_WIDTH_M = 0.5
CUPBOARD_HEIGHT_M = 2.0
CUPBOARD_X_M = (-0.73, -0.13)  # along the standing frame's x: behind the arms, beside the base's rear half
START_BACK_M = 1.2  # the robot starts this far behind the standing pose, facing the slot
# No wall-clock budget: the node budget bounds the search, and a time limit would make the outcome
# depend on how loaded the machine is.
# No base margin: the slot is built 1 cm wider than the base either side, and with the default
# margin (2 cm) the search would not drive into it at all.
UNTIMED = replace(GenerationConfig(), max_seconds_per_attempt=math.inf, base_margin_m=0.0)
WITHOUT = replace(UNTIMED, plans_per_phase=1)
# The default of 3 solves this seed too; 4 leaves a plan of slack. (Seeds 1-7 pass with 4. With seed 0
# a perturbation of the first base fits the slot and, with its two arm IK solutions, adds two more
# trapped plans: it needs 6 plans per phase and ~45 s.)
WITH = replace(UNTIMED, plans_per_phase=4)


@dataclass(frozen=True)
class Alcove:
    scene: SceneSpec
    T_stand: np.ndarray  # world pose of the source-relative base of phase 0 (the standing frame)

    @property
    def stand_xyyaw(self) -> tuple[float, float, float]:
        T = self.T_stand
        return float(T[0, 3]), float(T[1, 3]), math.atan2(T[1, 0], T[0, 0])


def build_alcove(task: TaskSpec, source_demo: Demo, phases: tuple[source.PhaseSegments, ...]) -> Alcove:
    """The task scene with the teacup moved to ``CUP_Y_M``, the two cupboards around the place the
    source stood relative to it at phase 0's pregrasp, and the robot facing that place."""
    spec = task.robot
    cup = task.scene.body("teacup")
    T_cup = cup.T_world_body.copy()
    T_cup[1, 3] = CUP_Y_M
    seg = next(s for s in phases[0].arms.values() if s is not None)
    pregrasp = min(s.mp_end_step for s in phases[0].arms.values() if s is not None)
    q_src = np.concatenate([source_demo.obs.q, source_demo.final.q])[pregrasp]
    T_stand = T_cup @ T_inv(seg.T_world_ref_src) @ T_from_xyyaw(*q_src[spec.group_indices("base")])
    x_mid, length = sum(CUPBOARD_X_M) / 2, CUPBOARD_X_M[1] - CUPBOARD_X_M[0]
    cupboards = []
    for side, sign in (("left", 1.0), ("right", -1.0)):
        lower = T_stand @ T_from_xyyaw(x_mid, sign * (SLOT_HALF_M + CUPBOARD_WIDTH_M / 2), 0.0)
        upper_width = SLOT_HALF_M + CUPBOARD_WIDTH_M - GAP_HALF_M
        upper = T_stand @ T_from_xyyaw(x_mid, sign * (GAP_HALF_M + upper_width / 2), 0.0)
        upper[2, 3] = SLOT_HEIGHT_M
        cupboards += [build_body(f"cupboard_{side}_lower", "wall", lower, {"size": [length, CUPBOARD_WIDTH_M, SLOT_HEIGHT_M]}),
                      build_body(f"cupboard_{side}_upper", "wall", upper,
                                 {"size": [length, upper_width, CUPBOARD_HEIGHT_M - SLOT_HEIGHT_M]})]
    start = T_stand @ T_from_xyyaw(-START_BACK_M, 0.0, 0.0)
    yaw = math.atan2(T_stand[1, 0], T_stand[0, 0])
    bodies = tuple(b.with_pose(T_cup) if b.name == "teacup" else b for b in task.scene.bodies) + tuple(cupboards)
    return Alcove(replace(task.scene, bodies=bodies, robot_base_xyyaw=(float(start[0, 3]), float(start[1, 3]), yaw)), T_stand)


@pytest.fixture(scope="module")
def task():
    return load_task("tidy_table")


@pytest.fixture(scope="module")
def source_demo(task):
    return load_demo(task.source_demo)


@pytest.fixture(scope="module")
def phases(task, source_demo):
    return source.segment_source(source_demo, task)


@pytest.fixture(scope="module")
def kin(task):
    return Kinematics(task.robot)


@pytest.fixture(scope="module")
def alcove(task, source_demo, phases):
    return build_alcove(task, source_demo, phases)


@pytest.fixture(scope="module")
def backend(task):
    with make_backend("pybullet", task.robot, task.backend_config(**GenerationConfig().backend_overrides())) as b:
        yield b


def make_attempt(task, source_demo, phases, alcove, backend, kin, config) -> Attempt:
    return Attempt(task, source_demo, phases, alcove.scene, backend, kin, get_method("momagen"), config,
                   np.random.default_rng(SEED))


def executed(graph: nx.DiGraph, phase: int) -> list[int]:
    """The search's ``execute`` nodes of ``phase``: one per plan whose drive succeeded."""
    return [n for n, d in graph.nodes(data=True) if d["kind"] == "execute" and d["values"].get("phase") == phase]


def first_tried_base(graph: nx.DiGraph) -> np.ndarray:
    """(x, y, yaw) of the first base candidate of phase 0."""
    phase0 = next(n for n, d in graph.nodes(data=True) if d["kind"] == "phase" and d["values"]["phase"] == 0)
    base = min(n for n in graph.successors(phase0) if graph.nodes[n]["kind"] == "base")
    return np.array(graph.nodes[base]["values"]["xyyaw"], float)


def trapped(graph: nx.DiGraph, execute: int) -> bool:
    """Whether phase 1 was searched after the phase-0 plan of ``execute`` and every drive of it failed."""
    plan = next(iter(graph.predecessors(execute)))
    phase1 = next((n for n in graph.successors(plan) if graph.nodes[n]["kind"] == "phase"), None)
    if phase1 is None:
        return False
    drives = [graph.nodes[n]["outcome"] for n in nx.descendants(graph, phase1) if graph.nodes[n]["kind"] == "base_plan"]
    return bool(drives) and all(outcome == "fail" for outcome in drives)


def test_the_slot_takes_the_tucked_robot_but_not_the_carry_pose(task, source_demo, phases, alcove, backend, kin):
    spec = task.robot
    base_idx = spec.group_indices("base")
    world = CollisionWorld(spec, alcove.scene)
    x, y, yaw = alcove.stand_xyyaw
    assert not world.base_footprint_in_collision(x, y, yaw)
    for dx, dy, dyaw in ((0.0, 0.02, 0.0), (0.0, -0.02, 0.0), (0.0, 0.0, 0.06), (0.0, 0.0, -0.06)):
        assert world.base_footprint_in_collision(x + dx, y + dy, yaw + dyaw), (dx, dy, dyaw)
    attempt = make_attempt(task, source_demo, phases, alcove, backend, kin, WITH)  # for the source's driving poses
    out = T_from_xyyaw(*alcove.stand_xyyaw) @ T_from_xyyaw(-START_BACK_M, 0.0, 0.0)
    line = np.array([[x, y, yaw], [out[0, 3], out[1, 3], yaw]])
    # Phase 0 drives with the arms tucked; phase 1 with the teacup, torso turned and right arm out.
    for pose, fits in ((attempt.source.carry_pose(0), True), (attempt.source.carry_pose(1), False)):
        valid = motion.base_validity(world, pose, base_idx)
        assert valid(x, y, yaw)  # collision-free where it stands ...
        assert motion.interpolate_check(lambda p, valid=valid: valid(*p), line[0], line[1], 0.02, yaw_index=2) == fits  # backing out


def test_without_backtracking_the_attempt_fails_in_phase_1(task, source_demo, phases, alcove, backend, kin):
    attempt = make_attempt(task, source_demo, phases, alcove, backend, kin, WITHOUT)
    result: AttemptResult = attempt.run()
    graph = attempt.tree.graph
    assert not result.success and result.demo is None
    assert (result.failure, result.failure_phase) == ("base_plan", 1), result.reason
    assert np.allclose(first_tried_base(graph), alcove.stand_xyyaw, atol=2e-3)
    assert len(executed(graph, 0)) == 1 and not executed(graph, 1)
    assert trapped(graph, executed(graph, 0)[0])


def test_the_papers_budget_keeps_the_first_executed_plan_of_a_phase(task, source_demo, phases, alcove, backend, kin):
    """``backtrack_phases: false`` (``configs/paper_budget.yaml``): the plans that would solve it
    with backtracking are never tried; phase 1 still retries its own drives."""
    paper = load_config(Path(__file__).parents[1] / "configs" / "paper_budget.yaml")
    assert not paper.backtrack_phases and paper.plans_per_phase == 3
    attempt = make_attempt(task, source_demo, phases, alcove, backend, kin, replace(WITH, backtrack_phases=False))
    result = attempt.run()
    graph = attempt.tree.graph
    assert not result.success and (result.failure, result.failure_phase) == ("base_plan", 1), result.reason
    assert len(executed(graph, 0)) == 1 and trapped(graph, executed(graph, 0)[0])


def test_with_backtracking_another_base_solves_it(task, source_demo, phases, alcove, backend, kin):
    attempt = make_attempt(task, source_demo, phases, alcove, backend, kin, WITH)
    result = attempt.run()
    graph = attempt.tree.graph
    assert result.success, f"{result.failure} in phase {result.failure_phase}: {result.reason}"
    first = first_tried_base(graph)
    assert np.allclose(first, alcove.stand_xyyaw, atol=2e-3)
    runs = executed(graph, 0)
    assert len(runs) > 1 and trapped(graph, runs[0])
    assert len(executed(graph, 1)) >= 1
    step = result.marks[0]["left"][1]  # the phase-0 pregrasp step of the final demo
    final = result.demo.obs.q[step, task.robot.group_indices("base")]
    assert math.hypot(final[0] - first[0], final[1] - first[1]) > 0.3, final
