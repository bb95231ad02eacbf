"""Tests of momagen.tamp.samplers on the real R1 robot and the pick_cup task scene: base candidates
(footprint-free, within reach, target in the workspace heading range, sorted, rejections with
reasons, only rejections when the target is fenced in), torso look-at candidates, arm IK candidates
reaching the pregrasp within 1 mm / 1 degree, the gate, and seeded determinism."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from momagen.planning.collision import CollisionWorld
from momagen.planning.kinematics import Kinematics
from momagen.sim_backends import make_backend
from momagen.tamp.arm_samplers import GateResult, arm_ik_candidates, gate
from momagen.tamp.gaze import gaze_angles
from momagen.tamp.samplers import (
    BaseCandidate,
    ReachModel,
    Rejection,
    base_pose_candidates,
    torso_candidates,
)
from momagen.tamp.visibility import make_visibility_fn, object_surface_points
from momagen.taskspec.task import load_task
from momagen.world.bodies import BodySpec, Shape
from momagen.world.geometry import T_from_xyyaw, make_T, pose_error, wrap_angle
from momagen.world.scene import SceneSpec

BASE_STAGES = {"base_footprint", "base_reach", "base_visibility"}
ARM_STAGES = {"arm_ik", "arm_collision", "contact_ik", "contact_collision"}
# The source demo's grasp of the cup, in the cup frame: pregrasp 12 cm behind, approach, lift.
CUP_EEF_OFFSETS = [(-0.12, 0.0, 0.044), (-0.06, 0.0, 0.044), (-0.002, 0.0, 0.044), (0.0, 0.0, 0.1), (0.0, 0.0, 0.174)]
# Where the source demo grasps from: its base and torso at the pregrasp.
SOURCE_BASE = (1.27, -1.8, 0.0)
SOURCE_TORSO = (0.569, -1.52, 1.6, -0.156)


@pytest.fixture(scope="module")
def task():
    return load_task("pick_cup")


@pytest.fixture(scope="module")
def spec(task):
    return task.robot


@pytest.fixture(scope="module")
def kin(spec):
    return Kinematics(spec)


@pytest.fixture(scope="module")
def world(spec, task):
    return CollisionWorld(spec, task.scene)


@pytest.fixture(scope="module")
def sim(spec, task):
    with make_backend("pybullet", spec) as backend:
        backend.load_scene(task.scene)
        backend.save_state()  # a save refreshes the collision broadphase that ray casts read
        yield backend


@pytest.fixture(scope="module")
def reach(kin):
    return ReachModel.build(kin)


@pytest.fixture(scope="module")
def poses(task):
    T_cup = task.scene.body("cup").T_world_body
    return [T_cup @ make_T(o) for o in CUP_EEF_OFFSETS]


@pytest.fixture(scope="module")
def look(task):
    return task.scene.body("cup").T_world_body[:3, 3] + np.array([0.0, 0.0, 0.05])


def _split(items):
    cands = [c for c in items if isinstance(c, BaseCandidate)]
    rejections = [c for c in items if isinstance(c, Rejection)]
    assert len(cands) + len(rejections) == len(items)
    return cands, rejections


# ---------------------------------------------------------------------------------------------- reach model
def test_reach_model_matches_kinematics_reach_margin(kin, reach, poses):
    rng = np.random.default_rng(3)
    for _ in range(20):
        T_world_base = T_from_xyyaw(*rng.uniform(-2, 2, 2), rng.uniform(-math.pi, math.pi))
        p = poses[0][:3, 3]
        p_base = (np.linalg.inv(T_world_base) @ np.append(p, 1.0))[:3]
        k = int(rng.integers(len(reach.torso_qs)))
        expected = kin.reach_margin("left", T_world_base, p, reach.torso_qs[k])
        assert reach.margins(["left"], p_base[None])[k] == pytest.approx(expected, abs=1e-9)


# ---------------------------------------------------------------------------------------------- base poses
def test_base_candidates_are_free_within_reach_in_heading_range_and_sorted(spec, kin, world, sim, reach, poses, look):
    targets = [("left", T) for T in poses]
    q_current = spec.keyframe_q("canonical")
    items = list(base_pose_candidates(spec, kin, world, targets, look, np.random.default_rng(0), n=200, q_current=q_current,
                                      backend=sim, object_name="cup", reach=reach, min_visible_fraction=0.3))
    cands, rejections = _split(items)
    assert len(items) == 200 and len(cands) >= 20
    anchor = np.mean([T[:3, 3] for T in poses], axis=0)
    lo, hi = spec.arm_workspace_heading_rad
    for c in cands:
        assert not world.base_footprint_in_collision(c.x, c.y, c.yaw)
        margins = [kin.reach_margin("left", c.T_world_base, T[:3, 3], c.torso_q) for T in poses]
        assert min(margins) == pytest.approx(c.reach_margin_m, abs=1e-9) and c.reach_margin_m >= 0.02
        bearing = float(wrap_angle(math.atan2(anchor[1] - c.y, anchor[0] - c.x) - c.yaw))
        assert lo - 1e-9 <= bearing <= hi + 1e-9
        assert 0.3 - 1e-9 <= math.hypot(anchor[0] - c.x, anchor[1] - c.y) <= 1.2 + 1e-9
        assert 0.3 <= c.visible_fraction <= 1.0
    scores = [c.score for c in cands]
    assert scores == sorted(scores, reverse=True)
    for r in rejections:
        assert r.stage in BASE_STAGES and r.reason and {"x", "y", "yaw"} <= set(r.values)
    np.testing.assert_allclose(sim.joint_positions(), sim.save_state().q)  # the state saver restored the robot


def _reaches(spec, kin, world, poses, look, xyyaw, rng) -> bool:
    """Whether a torso look-at and a collision-free arm IK through the contact poses exist from a base pose."""
    q = spec.keyframe_q("canonical", xyyaw)
    for q_torso in torso_candidates(kin, q, look, rng, 1):
        if not isinstance(q_torso, Rejection):
            return any(not isinstance(a, Rejection) for a in arm_ik_candidates(kin, world, q_torso, {"left": poses}, rng, True,
                                                                              2, target_object="cup"))
    return False


def test_base_sampling_beats_the_papers_uniform_ring(spec, kin, world, reach, poses, look):
    """Of 200 draws each, more of ours end in an arm IK solution than of the paper's ring (distance
    uniform in [0, 1.5] m, yaw so that the target lies in the workspace heading range)."""
    targets = [("left", T) for T in poses]
    ours = [(c.x, c.y, c.yaw) for c in base_pose_candidates(spec, kin, world, targets, look, np.random.default_rng(0),
                                                             n=200, reach=reach) if isinstance(c, BaseCandidate)]
    rng = np.random.default_rng(0)
    anchor = np.mean([T[:3, 3] for T in poses], axis=0)
    ring = []
    for _ in range(200):
        d, psi = rng.uniform(0.0, 1.5), rng.uniform(-math.pi, math.pi)
        xyyaw = (anchor[0] - d * math.cos(psi), anchor[1] - d * math.sin(psi), psi + rng.uniform(*spec.arm_workspace_heading_rad))
        if not world.base_footprint_in_collision(*xyyaw):
            ring.append(xyyaw)
    solved_ours = sum(_reaches(spec, kin, world, poses, look, c, np.random.default_rng(0)) for c in ours)
    solved_ring = sum(_reaches(spec, kin, world, poses, look, c, np.random.default_rng(0)) for c in ring)
    assert solved_ours > 1.5 * solved_ring, (solved_ours, solved_ring)


def test_fenced_target_yields_only_rejections(spec, kin, reach, poses, look):
    """A low platform all around the cup: no base pose within 1.5 m is free."""
    cup_xy = poses[0][:2, 3]
    platform = BodySpec("platform", "box", (Shape("box", (3.4, 3.4, 0.2), make_T((0, 0, 0.1))),),
                        make_T((cup_xy[0], cup_xy[1], 0.0)), category="furniture")
    fenced = CollisionWorld(spec, SceneSpec((platform,)))
    items = list(base_pose_candidates(spec, kin, fenced, [("left", poses[0])], look, np.random.default_rng(0), n=100,
                                      reach=reach))
    assert len(items) == 100 and all(isinstance(r, Rejection) and r.stage == "base_footprint" for r in items)


def test_base_candidates_are_deterministic(spec, kin, world, reach, poses, look):
    targets = [("left", T) for T in poses]

    def run(seed):
        out = []
        for c in base_pose_candidates(spec, kin, world, targets, look, np.random.default_rng(seed), n=80, reach=reach,
                                      q_current=spec.keyframe_q("canonical"), batch_size=40):
            out.append((c.stage, c.reason) if isinstance(c, Rejection) else (c.x, c.y, c.yaw, c.score))
        return out

    assert run(5) == run(5)
    assert run(5) != run(6)


# ---------------------------------------------------------------------------------------------- torso
def test_torso_candidates_aim_the_eyes_and_are_distinct(spec, kin, sim, look):
    q_base = spec.keyframe_q("canonical", SOURCE_BASE)
    items = list(torso_candidates(kin, q_base, look, np.random.default_rng(0), 6))
    qs = [q for q in items if not isinstance(q, Rejection)]
    assert qs
    torso = spec.group_indices("torso")
    others = np.setdiff1d(np.arange(len(q_base)), torso)
    for i, q in enumerate(qs):
        np.testing.assert_array_equal(q[others], q_base[others])
        assert gaze_angles(kin, q[None], look)[0] < math.radians(1.0)
        assert all(np.abs(q[torso] - p[torso]).max() > 0.05 for p in qs[:i])
    points = object_surface_points(sim.scene.body("cup"), 48, np.random.default_rng(0))
    visibility = make_visibility_fn(sim, spec, "cup", points)
    assert visibility(qs[0]) > 0.9
    impossible = list(torso_candidates(kin, q_base, look, np.random.default_rng(0), 3, visibility_fn=visibility,
                                       min_visible_fraction=1.01))
    assert impossible and all(isinstance(r, Rejection) and r.stage == "torso_visibility" for r in impossible)


# ---------------------------------------------------------------------------------------------- arm IK
def test_arm_ik_candidates_reach_the_pregrasp_from_ranked_bases(spec, kin, world, reach, poses, look):
    targets = [("left", T) for T in poses]
    rng = np.random.default_rng(0)
    q_current = spec.keyframe_q("canonical")
    cands = [c for c in base_pose_candidates(spec, kin, world, targets, look, rng, q_current=q_current, reach=reach)
             if isinstance(c, BaseCandidate)][:4]
    solutions, stages = [], Counter()
    eef = spec.arms["left"].eef_frame
    for c in cands:
        for q_torso in torso_candidates(kin, c.q(q_current, spec), look, rng, 2):
            if isinstance(q_torso, Rejection):
                continue
            for item in arm_ik_candidates(kin, world, q_torso, {"left": poses}, rng, True, 3, target_object="cup"):
                if isinstance(item, Rejection):
                    assert item.stage in ARM_STAGES and item.reason
                    stages[item.stage] += 1
                    continue
                np.testing.assert_array_equal(item[spec.group_indices("base")], [c.x, c.y, c.yaw])
                pos_err, rot_err = pose_error(kin.fk(item, eef), poses[0])
                assert pos_err <= 1e-3 and rot_err <= math.radians(1.0)
                assert not world.in_collision(item)
                solutions.append(item)
    assert len(solutions) >= 2, f"no arm IK from the best base candidates: {dict(stages)}"


def test_arm_ik_candidates_chain_through_contacts_and_explain_failures(spec, kin, world, poses):
    q = spec.keyframe_q("untucked", SOURCE_BASE)
    q[spec.group_indices("torso")] = SOURCE_TORSO
    items = list(arm_ik_candidates(kin, world, q, {"left": poses}, np.random.default_rng(0), False, 3, target_object="cup"))
    sols = [s for s in items if not isinstance(s, Rejection)]
    assert sols
    # every subsampled contact pose is reachable by chaining arm-only solves from the solution
    q_k = sols[0]
    for T in poses[1:]:
        result = kin.solve_arm("left", T, q_k, np.random.default_rng(0))
        assert result.success
        q_k = result.q
    far = [T_from_xyyaw(5.0, 5.0, 0.0) @ make_T((0, 0, 1.0))] + poses[1:]
    failed = list(arm_ik_candidates(kin, world, q, {"left": far}, np.random.default_rng(0), False, 2))
    assert len(failed) == 2 and all(isinstance(r, Rejection) and r.stage == "arm_ik" and "beyond reach" in r.reason
                                    for r in failed)
    again = list(arm_ik_candidates(kin, world, q, {"left": poses}, np.random.default_rng(0), False, 3, target_object="cup"))
    assert len(again) == len(items) and all(
        (a.reason == b.reason) if isinstance(a, Rejection) else np.array_equal(a, b) for a, b in zip(items, again))


def test_bimanual_arm_ik(spec, kin, world, poses):
    """Both arms at once (with the torso) on mirrored targets near the chest."""
    q = spec.keyframe_q("untucked", (0.0, 0.0, 0.0))
    T_left, T_right = kin.fk(q, spec.arms["left"].eef_frame), kin.fk(q, spec.arms["right"].eef_frame)
    targets = {"left": [make_T((0.05, 0.0, -0.05)) @ T_left], "right": [make_T((0.05, 0.0, -0.05)) @ T_right]}
    sols = [s for s in arm_ik_candidates(kin, CollisionWorld(spec), q, targets, np.random.default_rng(0), True, 2)
            if not isinstance(s, Rejection)]
    assert sols
    for side in ("left", "right"):
        pos_err, rot_err = pose_error(kin.fk(sols[0], spec.arms[side].eef_frame), targets[side][0])
        assert pos_err <= 1e-3 and rot_err <= math.radians(1.0)


def test_arm_ik_keeps_a_holding_arm_where_it_holds(spec, kin):
    """One arm reaches with the torso while the other only holds: with ``hold`` the holding hand
    stays at its pose (as if carrying a pan clear of the counter); without, it goes where the new
    torso takes it; where keeping it is impossible, the holding arm is left as it is instead."""
    q = spec.keyframe_q("untucked", (0.0, 0.0, 0.0))
    T_left, T_right = kin.fk(q, spec.arms["left"].eef_frame), kin.fk(q, spec.arms["right"].eef_frame)
    world = CollisionWorld(spec)
    left, right, torso = spec.group_indices("left_arm"), spec.group_indices("right_arm"), spec.group_indices("torso")

    def solve(offset, hold):
        reach = {"left": [make_T(offset) @ T_left]}
        sols = [s for s in arm_ik_candidates(kin, world, q, reach, np.random.default_rng(0), True, 2, hold=hold)
                if not isinstance(s, Rejection)]
        for sol in sols:
            assert pose_error(kin.fk(sol, spec.arms["left"].eef_frame), reach["left"][0])[0] <= 1e-3
        return sols

    held, free = solve((0.1, 0.2, 0.0), {"right": T_right}), solve((0.1, 0.2, 0.0), None)
    assert held and free
    assert np.max(np.abs(held[0][torso] - q[torso])) > 0.05  # the torso did move
    for sol in held:
        pos_err, rot_err = pose_error(kin.fk(sol, spec.arms["right"].eef_frame), T_right)
        assert pos_err <= 1e-3 and rot_err <= math.radians(1.0)
    assert pose_error(kin.fk(free[0], spec.arms["right"].eef_frame), T_right)[0] > 0.01
    np.testing.assert_array_equal(free[0][right], q[right])
    # Far and low, the bent torso would meet the holding elbow: the arm stays as it was.
    fallback = solve((0.25, 0.15, -0.25), {"right": T_right})
    assert fallback and not world.in_collision(fallback[0])
    np.testing.assert_array_equal(fallback[0][right], q[right])
    assert np.max(np.abs(fallback[0][left] - q[left])) > 0.05


# ---------------------------------------------------------------------------------------------- gate
def test_gate(spec, kin, world, sim, poses, look):
    at_table = spec.keyframe_q("untucked", SOURCE_BASE)
    at_table[spec.group_indices("torso")] = SOURCE_TORSO
    result = gate(kin, world, sim, at_table, {"left": poses}, look, 0.3, object_name="cup", rng=np.random.default_rng(0))
    assert isinstance(result, GateResult)
    ok, reason = result
    assert ok, reason
    assert result.q is not None and result.visible_fraction >= 0.3
    np.testing.assert_array_equal(result.q[spec.group_indices("base")], SOURCE_BASE)
    ok, reason = gate(kin, world, sim, spec.keyframe_q("canonical"), {"left": poses}, look, 0.3, object_name="cup",
                      rng=np.random.default_rng(0))
    assert not ok and "not reachable" in reason
