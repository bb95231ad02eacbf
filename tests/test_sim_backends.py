"""Tests of the simulator backend layer on the real R1 robot in ``demo_room``.

One conformance suite: every test that takes the ``name`` fixture runs on every registered backend
(a new backend gets these checks by registering). Where a backend cannot match PyBullet exactly,
:data:`TOLERANCES` says how far it may be off and why; PyBullet's own are the original ones."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from momagen.errors import MomagenError, SpecError, UnknownNameError
from momagen.planning.kinematics import Kinematics
from momagen.sim_backends import (
    GRASP_MODES,
    ActionError,
    BackendConfig,
    PyBulletBackend,
    SapienBackend,
    SimBackend,
    available_backends,
    make_backend,
    mass_properties,
)
from momagen.tamp.config import GenerationConfig
from momagen.world.bodies import BodySpec, Shape
from momagen.world.geometry import T_from_xyz_rpy, make_T
from momagen.world.robot import load_robot
from momagen.world.scene import load_scene

SCENE_PATH = Path(__file__).resolve().parents[1] / "momagen" / "scenes" / "demo_room.yaml"
BACKENDS = available_backends()


@dataclass(frozen=True)
class Tolerances:
    """How closely a backend must match the checks written for PyBullet."""

    exact_m: float = 1e-9
    """A position written (joint, body pose) and read back (m or rad)."""
    hold_m: float = 2e-3
    """A joint held at its target for a second."""
    squeeze_rel: float = 0.15
    """Relative error of each finger's contact normal force against ``gripper.max_force`` in a grasp."""


TOLERANCES = {
    # PhysX keeps its state in float32: a written 0.85 rad reads back as 0.85000002. Its fingers
    # press the lifted cup with 49-51 N of the drive's 60 N (the rest does not reach the contacts).
    "sapien": Tolerances(exact_m=2e-6, squeeze_rel=0.2),
}


def tol(name: str) -> Tolerances:
    return TOLERANCES.get(name, Tolerances())


@pytest.fixture(scope="module")
def spec():
    return load_robot("r1")


@pytest.fixture(scope="module")
def scene():
    """demo_room with the robot at the origin facing +x: the table and its cup in front."""
    return replace(load_scene(SCENE_PATH), robot_base_xyyaw=(0.0, 0.0, 0.0), robot_keyframe="canonical")


@pytest.fixture(scope="module")
def kin(spec):
    return Kinematics(spec)


@pytest.fixture(params=BACKENDS)
def name(request):
    """The name of each registered backend in turn."""
    return request.param


@pytest.fixture
def sim(name, spec, scene):
    with make_backend(name, spec) as backend:
        backend.load_scene(scene)
        yield backend


def hold(sim: SimBackend, q: np.ndarray, grip: tuple[float, float], steps: int) -> None:
    for _ in range(steps):
        sim.step(sim.robot.action_from_q(q, grip))


def move(sim: SimBackend, q_from: np.ndarray, q_to: np.ndarray, grip: tuple[float, float], min_s: float = 0.3) -> None:
    """Joint-space line from ``q_from`` to ``q_to`` at most at 2/3 of the velocity limits."""
    duration = max(min_s, 1.5 * float(np.max(np.abs(q_to - q_from) / sim.robot.velocity_limits())))
    n = int(math.ceil(duration / sim.control_dt))
    for i in range(1, n + 1):
        sim.step(sim.robot.action_from_q(q_from + (q_to - q_from) * i / n, grip))


def side_grasp_plan(sim: SimBackend, kin: Kinematics) -> tuple[float, list[np.ndarray]]:
    """Joint waypoints of a left-hand side grasp of the cup: above the pre-grasp, pre-grasp, grasp, lifted.

    The demo room's cup has its handle towards the robot; it is turned so that the handle points
    away and two flat faces of its 10-sided wall face the fingers (choosing grasps is not the
    backend's job). The base stands 0.25 m in front of the start, out of the table's way.
    """
    T_cup = sim.object_pose("cup")
    turned = T_from_xyz_rpy(T_cup[:3, 3], (0.0, 0.0, math.pi + math.pi / 10))
    sim.set_object_pose("cup", turned)
    centre = T_cup[:3, 3] + np.array([0.0, 0.0, 0.05])  # mid height of the 10 cm cup
    rng = np.random.default_rng(0)
    q = sim.robot.keyframe_q("untucked", (0.25, 0.0, 0.0))
    waypoints = []
    for offset in ([-0.12, 0, 0.12], [-0.12, 0, 0], [0, 0, 0], [0, 0, 0.13]):
        result = kin.solve_arm_torso("left", T_from_xyz_rpy(centre + np.array(offset)), q, rng)
        assert result.success, result.reason
        q = result.q
        waypoints.append(q)
    return float(T_cup[2, 3]), waypoints


# ---------------------------------------------------------------- registry and configuration
def test_registry_lists_pybullet_and_rejects_unknown_names(spec):
    assert {"pybullet", "sapien"} <= set(available_backends())
    with pytest.raises(UnknownNameError, match="pybullet"):
        make_backend("no_such_sim", spec)


def test_config_is_validated_and_merged_strictly():
    assert BackendConfig().substeps == 2
    with pytest.raises(SpecError, match="multiple of control_hz"):
        BackendConfig(physics_hz=100.0)
    with pytest.raises(SpecError, match="physical, assisted"):
        BackendConfig(grasp_mode="magic")
    with pytest.raises(SpecError, match="solver_iterations"):
        BackendConfig(solver_iterations=0)
    with pytest.raises(SpecError, match="valid ones are"):
        BackendConfig.from_dict({"physics_herz": 120})
    cfg = BackendConfig.from_dict({"physics_hz": 120.0, "grasp_mode": "assisted"})
    assert BackendConfig.from_dict(cfg.to_dict()) == cfg


def test_sapien_caps_the_tgs_position_iterations_and_says_so(spec, scene):
    """The generic count is PhysX's up to the cap (the default 20 as given), generation's 100 is capped;
    the articulation and the bodies run what ``solver_settings`` reports."""
    if "sapien" not in BACKENDS:
        pytest.skip("sapien is not installed")
    from momagen.sim_backends.sapien_backend import TGS_POSITION_ITERATIONS_MAX, tgs_position_iterations

    assert tgs_position_iterations(20) == 20 and tgs_position_iterations(100) == TGS_POSITION_ITERATIONS_MAX
    for n in (20, GenerationConfig().solver_iterations):
        config = BackendConfig(solver_iterations=n)
        with make_backend("sapien", spec, config) as sim:
            sim.load_scene(scene)
            settings = sim.solver_settings(config)
            assert settings["position_iterations"] == tgs_position_iterations(n)
            assert sim.articulation.get_solver_position_iterations() == settings["position_iterations"]
            cup = sim._components["cup"]
            assert cup.get_solver_position_iterations() == settings["position_iterations"]
            assert sim.articulation.get_solver_velocity_iterations() == settings["velocity_iterations"] == 1


def test_mass_properties_of_an_offset_box():
    body = BodySpec("b", "box", (Shape("box", (0.2, 0.4, 0.6), T_from_xyz_rpy((0.1, 0.0, 0.3))),), np.eye(4), mass=2.0)
    mp = mass_properties(body)
    assert np.allclose(mp.T_body_com[:3, 3], (0.1, 0.0, 0.3))
    expected = 2.0 / 12.0 * np.array([0.4**2 + 0.6**2, 0.2**2 + 0.6**2, 0.2**2 + 0.4**2])
    assert np.allclose(mp.T_body_com[:3, :3], np.eye(3)) and np.allclose(mp.inertia_diag, expected)


# ---------------------------------------------------------------- state reads and writes
def test_step_validates_the_action(sim):
    with pytest.raises(ActionError, match=r"shape \(21,\)"):
        sim.step(np.zeros(20))
    bad = sim.robot.action_from_q(sim.joint_positions())
    bad[4] = np.nan
    with pytest.raises(ActionError, match="non-finite"):
        sim.step(bad)


def test_scene_loads_in_keyframe_and_link_poses_match_kinematics(sim, spec, scene, kin):
    q = sim.joint_positions()
    assert np.allclose(q, spec.keyframe_q(scene.robot_keyframe, scene.robot_base_xyyaw), atol=tol(sim.name).exact_m)
    assert sim.gripper_width("left") == pytest.approx(2 * spec.gripper.open)
    for frame in (spec.arms["left"].eef_frame, spec.cameras["eyes"].frame, spec.base_link, spec.links[0]):
        assert np.allclose(sim.link_pose(frame), kin.fk(q, frame), atol=1e-6), frame
    hold(sim, q, (-1, -1), 30)
    assert np.allclose(sim.joint_positions(), q, atol=tol(sim.name).hold_m)
    assert sim.held_object("left") is None and sim.time_s == pytest.approx(1.0)


def test_object_pose_round_trips_the_body_frame(sim, scene):
    exact = tol(sim.name).exact_m
    for body in scene.bodies:
        assert np.allclose(sim.object_pose(body.name), body.T_world_body, atol=exact), body.name
    T = T_from_xyz_rpy((0.9, -0.1, 0.9), (0.3, -0.2, 1.0))
    sim.set_object_pose("cup", T)
    assert np.allclose(sim.object_pose("cup"), T, atol=exact)
    sim.set_object_pose("cup", scene.body("cup").T_world_body)
    hold(sim, sim.joint_positions(), (-1, -1), 15)
    assert np.allclose(sim.object_pose("cup"), scene.body("cup").T_world_body, atol=1e-3)
    with pytest.raises(UnknownNameError, match="cup"):
        sim.object_pose("mug")


def test_base_and_joints_respect_velocity_limits(sim, spec):
    """Far targets are approached at the velocity limits, not beyond them. SAPIEN's implicit drives
    once moved the base at 0.53 of its limit (0.316 of 0.6 m/s), so replays of PyBullet demos lagged
    0.24 m behind while driving."""
    q = sim.joint_positions()
    target = q.copy()
    target[spec.group_indices("base")] = (1.0, 0.5, 3.0)
    target[spec.group_indices("left_arm")[0]] += 1.0
    limits = spec.velocity_limits()
    peak = np.zeros_like(q)
    for _ in range(20):
        sim.step(spec.action_from_q(target))
        peak = np.maximum(peak, np.abs(sim.joint_velocities()))
    # The clamp is on the motor's velocity target; the solver lets coupled joints overshoot it by a few %.
    over = np.flatnonzero(peak > limits * 1.05)
    assert not over.size, [(spec.joint_names[i], peak[i]) for i in over]
    base = spec.group_indices("base")
    assert np.all(peak[base] > 0.95 * limits[base]), (peak[base], limits[base])


def test_generation_backend_tracks_a_reach_that_moves_torso_and_arm_together(name, spec, scene):
    """A reach towards a counter (torso bends and turns while the left arm unfolds, 0.6 of the
    velocity limits) with the generator's backend settings: every torso joint stays within 0.03 rad
    of its command (0.011 rad). With the backend's default 20 solver iterations the torso falls 0.28
    rad behind; on tidy_table such lag pushed the hand into the counter."""
    floor_only = replace(scene, bodies=tuple(b for b in scene.bodies if b.kind == "floor"))
    start = np.array([0, 0, 0, 0.27, -0.83, 0.63, 0.42, 1.45, 0, -2.3, 0, 0.85, 0, 0.05, 0.05,
                      1.45, 0, -2.3, 0, 0.85, 0, 0.05, 0.05])
    goal = np.array([0, 0, 0, 0.48, -0.06, -0.17, -0.46, 0.86, 1.25, -0.9, -1.12, 1.65, 0.18, 0.05, 0.05,
                     0.6, 0, -1.2, 0, 0.6, 0, 0.05, 0.05])
    torso = spec.group_indices("torso")
    with make_backend(name, spec, BackendConfig(**GenerationConfig().backend_overrides())) as sim:
        sim.load_scene(floor_only)
        sim.set_robot_q(start)
        n = int(math.ceil(np.max(np.abs(goal - start) / (0.6 * spec.velocity_limits())) / sim.control_dt))
        worst = 0.0
        for k in range(1, n + 1):
            q = start + (goal - start) * k / n
            sim.step(spec.action_from_q(q, (-1.0, -1.0)))
            worst = max(worst, float(np.max(np.abs(sim.joint_positions()[torso] - q[torso]))))
    assert worst < 0.03


def test_contacts_are_named_and_oriented(sim, spec):
    hold(sim, sim.joint_positions(), (-1, -1), 3)
    on_cup = [c for c in sim.contacts("cup") if c.body_b == "table"]
    assert on_cup and all(c.body_a == "cup" and c.link_a == "cup" for c in on_cup)
    assert all(c.normal[2] > 0.99 for c in on_cup)  # from the table (B) up to the cup (A)
    assert sum(c.normal_force for c in on_cup) == pytest.approx(0.15 * 9.81, rel=0.1)
    reverse = sim.contacts("table", "cup")
    assert reverse and all(c.body_a == "table" and c.body_b == "cup" and c.normal[2] < -0.99 for c in reverse)
    assert not sim.contacts(spec.name, "cup")


def test_two_backends_live_in_one_process(name, spec, scene):
    with make_backend(name, spec) as a, make_backend(name, spec) as b:
        a.load_scene(scene)
        b.load_scene(scene)
        q = a.joint_positions()
        target = q.copy()
        target[0] += 0.3
        hold(a, target, (-1, -1), 15)
        assert a.base_pose()[0] > 0.2 and b.base_pose()[0] == pytest.approx(0.0, abs=1e-6)


# ---------------------------------------------------------------- sensing
def test_render_ids_and_depth_match_ray_casts(sim):
    img = sim.render("eyes", 128, 128)
    seg, depth = img.segmentation, img.depth_m
    assert img.rgb.shape == (128, 128, 3) and img.rgb.dtype == np.uint8
    assert depth.dtype == np.float32 and seg.dtype == np.int32
    ids = set(np.unique(seg).tolist())
    assert {sim.object_id("cup"), sim.object_id("table"), sim.robot_id} <= ids
    # The cup's centre projects onto cup pixels: checks K, T_world_camera and the image orientation.
    p_cam = np.linalg.inv(img.T_world_camera) @ np.append(sim.object_pose("cup")[:3, 3] + (0, 0, 0.05), 1.0)
    u, v, w = img.K @ np.array([-p_cam[1], -p_cam[2], p_cam[0]])
    assert seg[int(v / w), int(u / w)] == sim.object_id("cup")

    rows, cols = np.mgrid[4:124:6, 4:124:6]
    rows, cols = rows.ravel(), cols.ravel()
    d_opt = np.linalg.inv(img.K) @ np.stack([cols + 0.5, rows + 0.5, np.ones_like(cols, dtype=float)])
    d_world = img.T_world_camera[:3, :3] @ np.stack([d_opt[2], -d_opt[0], -d_opt[1]])  # optical -> body axes
    origin = img.T_world_camera[:3, 3]
    hits = sim.ray_cast(np.tile(origin, (len(rows), 1)), origin + 12.0 * d_world.T)
    ray_depth = (hits.position - origin) @ img.T_world_camera[:3, 0]
    # Compare away from depth edges (second differences allow slanted surfaces) and the robot,
    # whose visual shapes differ from the collision shapes the rays hit.
    d = depth.astype(float)
    curvature = np.maximum(np.abs(d[rows, cols - 1] + d[rows, cols + 1] - 2 * d[rows, cols]),
                           np.abs(d[rows - 1, cols] + d[rows + 1, cols] - 2 * d[rows, cols]))
    same_body = np.all([seg[rows + dr, cols + dc] == seg[rows, cols] for dr in (-1, 0, 1) for dc in (-1, 0, 1)], axis=0)
    smooth = (curvature < 0.01) & same_body & (seg[rows, cols] != sim.robot_id) & hits.hit
    assert smooth.sum() > 200
    assert np.mean(np.abs(ray_depth[smooth] - depth[rows, cols][smooth]) < 0.01) > 0.97
    assert np.mean(hits.body_id[smooth] == seg[rows, cols][smooth]) > 0.97


def test_render_view_and_the_wrist_camera_see_the_expected_bodies(sim):
    cup = sim.object_pose("cup")[:3, 3] + (0.0, 0.0, 0.05)
    T_world_view = make_T(cup + (-0.5, 0.0, 0.0))  # +x forward: looking at the cup along world +x
    img = sim.render_view(T_world_view, 40.0, 64, 48)
    assert img.segmentation.shape == (48, 64) and img.segmentation[24, 32] == sim.object_id("cup")
    axis = sim.ray_cast(T_world_view[None, :3, 3], T_world_view[None, :3, 3] + (1.0, 0.0, 0.0))
    assert axis.body_id[0] == sim.object_id("cup")  # the handle, which faces -x
    assert img.depth_m[24, 32] == pytest.approx(axis.fraction[0], abs=0.005)
    wrist = sim.render("left_wrist", 64, 64)
    assert sim.robot_id in wrist.segmentation  # its own fingers and palm


def test_ray_cast_chunks_large_batches_and_reports_misses(sim):
    xy = np.random.default_rng(1).uniform(-3.5, 3.5, size=(17000, 2))
    down = sim.ray_cast(np.c_[xy, np.full(len(xy), 3.0)], np.c_[xy, np.full(len(xy), -1.0)])
    assert down.hit.all() and np.all((down.fraction > 0) & (down.fraction < 1))
    assert set(np.unique(down.body_id)) >= {sim.object_id("floor"), sim.object_id("table")}
    assert np.allclose(down.normal[down.body_id == sim.object_id("floor")], (0, 0, 1), atol=1e-6)
    up_ends = np.c_[xy[:10], np.full(10, 5.0)]
    up = sim.ray_cast(np.c_[xy[:10], np.full(10, 3.0)], up_ends)
    assert not up.hit.any() and np.all(up.body_id == -1) and np.all(up.fraction == 1.0)
    assert np.array_equal(up.position, up_ends) and not up.normal.any()


# ---------------------------------------------------------------- state save and restore
def _trajectory(sim: SimBackend, actions: list[np.ndarray]) -> list[np.ndarray]:
    out = []
    for a in actions:
        sim.step(a)
        out.append(np.concatenate([sim.joint_positions(), sim.object_pose("cup").ravel(),
                                   sim.object_pose("plate").ravel()]))
    return out


def _grasp_and_lift(sim: SimBackend, spec, kin) -> list[np.ndarray]:
    """The left hand's side grasp of the cup and its lift, from the pregrasp (where the robot is put)."""
    _, (_, q_pre, q_grasp, q_lift) = side_grasp_plan(sim, kin)
    sim.set_robot_q(q_pre)
    actions = [spec.action_from_q(q_pre + (q_grasp - q_pre) * min(1.0, i / 15), (-1, -1)) for i in range(20)]
    actions += [spec.action_from_q(q_grasp, (1, -1))] * 20
    return actions + [spec.action_from_q(q_grasp + (q_lift - q_grasp) * i / 20, (1, -1)) for i in range(1, 21)]


@pytest.mark.parametrize("grasp_mode", GRASP_MODES)
def test_a_save_never_changes_the_run(name, spec, scene, kin, grasp_mode):
    """Where restores are not exact (PyBullet), a save must not perturb the run it is taken in: a
    plate pinched by its rim would tilt in the hand at every snapshot of the search. (An exact
    backend may reset its solver caches at a save to make its restores exact.)"""
    with make_backend(name, spec, BackendConfig(grasp_mode=grasp_mode)) as sim:
        if sim.save_changes_run:
            pytest.skip(f"{name}'s saves reset solver caches")
        sim.load_scene(scene)
        actions = _grasp_and_lift(sim, spec, kin)
        plain = _trajectory(sim, actions)
        sim.load_scene(scene)
        _grasp_and_lift(sim, spec, kin)
        saved = []
        for k in (10, 30, 45):  # before the grasp, squeezing, lifting
            saved += _trajectory(sim, actions[len(saved):k])
            sim.save_state()
        saved += _trajectory(sim, actions[len(saved):])
        assert all(np.array_equal(a, b) for a, b in zip(plain, saved))


def test_looking_in_a_state_saver_leaves_a_plain_run_plain(name, spec, scene, kin):
    """A sampler's teleport of the robot, undone by its state saver with no step in between, leaves
    the run bit for bit what it would have been, and the backend still vouches for it
    (``pass_repeats``); a teleported object ends that on PyBullet, a restore after steps does not."""
    with make_backend(name, spec, BackendConfig(grasp_mode="physical")) as sim:
        sim.load_scene(scene)
        actions = _grasp_and_lift(sim, spec, kin)
        plain = _trajectory(sim, actions)
        sim.load_scene(scene)
        _grasp_and_lift(sim, spec, kin)
        looked = _trajectory(sim, actions[:5])  # the hand still in the air: the robot touches nothing
        with sim.state_saver():
            sim.set_robot_q(spec.keyframe_q("canonical", (2.0, 1.0, 0.5)))
            sim.render(spec.head_camera, 32, 32)
        looked += _trajectory(sim, actions[5:])
        assert sim.pass_repeats
        if sim.save_changes_run:  # SAPIEN resumes from the blob its save packed (1.3 mm off once the fingers touch)
            assert np.abs(np.array(plain) - np.array(looked)).max() < 5e-3
            return
        assert all(np.array_equal(a, b) for a, b in zip(plain, looked))
        with sim.state_saver():
            sim.set_object_pose("cup", make_T((3.0, 3.0, 1.0)))
        assert not sim.pass_repeats
        sim.load_scene(scene)
        start = sim.save_state()
        sim.step(actions[0])
        sim.restore_state(start)
        assert sim.pass_repeats  # restores are exact: the run is again what its actions give


@pytest.mark.parametrize("grasp_mode", GRASP_MODES)
def test_a_look_while_holding_leaves_the_run_as_it_was(name, spec, scene, kin, grasp_mode):
    """A look (``looking()``) starts from the world as it is, may move the robot and what it holds
    anywhere, and the run goes on as without it, still vouched for (``pass_repeats``): on PyBullet
    bit for bit, where the same teleports in a state saver end the vouching (the cup in the hand)."""
    with make_backend(name, spec, BackendConfig(grasp_mode=grasp_mode)) as sim:
        sim.load_scene(scene)
        actions = _grasp_and_lift(sim, spec, kin)
        plain = _trajectory(sim, actions)
        sim.load_scene(scene)
        _grasp_and_lift(sim, spec, kin)
        looked = _trajectory(sim, actions[:50])  # lifting the cup
        q, cup = sim.joint_positions(), sim.object_pose("cup")
        far = make_T((3.0, 3.0, 1.0))
        with sim.looking() as world:
            assert np.allclose(world.joint_positions(), q) and np.allclose(world.object_pose("cup"), cup)
            world.set_robot_q(spec.keyframe_q("canonical", (2.0, 1.0, 0.5)))
            world.set_object_pose("cup", far)
            seen = world.ray_cast(far[None, :3, 3] + (0.0, 0.0, 1.0), far[None, :3, 3] - (0.0, 0.0, 1.0))
            assert seen.body_id[0] == world.object_id("cup")
            world.render(spec.head_camera, 32, 32)
        assert np.array_equal(sim.joint_positions(), q) and np.array_equal(sim.object_pose("cup"), cup)
        looked += _trajectory(sim, actions[50:])
        assert sim.pass_repeats and sim.held_object("left") == "cup"
        if sim.save_changes_run:  # the look is a state saver here (SAPIEN resumes from its save's blob)
            assert np.abs(np.array(plain) - np.array(looked)).max() < 5e-3
            return
        assert all(np.array_equal(a, b) for a, b in zip(plain, looked))
        with sim.state_saver():
            sim.set_robot_q(spec.keyframe_q("canonical", (2.0, 1.0, 0.5)))
        assert not sim.pass_repeats  # the robot moved while touching the cup


@pytest.mark.parametrize("grasp_mode", GRASP_MODES)
def test_restore_returns_the_saved_state_and_repeats_the_run(name, spec, scene, kin, grasp_mode):
    """Joint and body states come back exactly; the run after a restore repeats bit for bit where
    the backend says so (``exact_restore``: both shipped backends), else the grasp and lift to
    within 5 mm."""
    with make_backend(name, spec, BackendConfig(grasp_mode=grasp_mode)) as sim:
        sim.load_scene(scene)
        actions = _grasp_and_lift(sim, spec, kin)

        def same(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
            if sim.exact_restore:
                return all(np.array_equal(x, y) for x, y in zip(a, b))
            return len(a) == len(b) and bool(np.abs(np.array(a) - np.array(b)).max() < 5e-3)

        start = sim.save_state()
        first = _trajectory(sim, actions)
        assert sim.held_object("left") == "cup"
        sim.restore_state(start)
        assert sim.time_s == pytest.approx(start.time_s) and sim.held_object("left") is None
        assert np.array_equal(sim.joint_positions(), start.q) and np.array_equal(sim.joint_velocities(), start.qd)
        assert all(np.allclose(sim.object_pose(n), T, atol=1e-6) for n, T in start.object_poses.items())
        again = _trajectory(sim, actions)
        assert same(first, again) and sim.held_object("left") == "cup"


        sim.restore_state(start)
        _trajectory(sim, actions[:30])
        middle = sim.save_state()  # squeezing the cup
        if grasp_mode == "assisted":
            assert [a.obj for a in middle.attachments] == ["cup"]
        rest = _trajectory(sim, actions[30:])
        sim.restore_state(middle)
        assert sim.held_object("left") == "cup" and sim.time_s == pytest.approx(middle.time_s)
        tail = _trajectory(sim, actions[30:])
        assert same(rest, tail) and sim.held_object("left") == "cup"

        sim.load_scene(scene)
        with pytest.raises(MomagenError, match="before the last load_scene"):
            sim.restore_state(start)


def test_a_state_saver_that_moves_the_robot_leaves_a_friction_grasp_as_it_was(name, spec, scene, kin):
    """The search's visibility checks move the robot inside a state saver (away from what it holds,
    which stays behind). Restoring must leave the friction grasp as a saver that moved nothing does:
    PyBullet used to take its canonical sleep step in the moved configuration, whose collision
    detection dropped the fingers' contact manifolds, and the cup, squeezed again from one new
    contact point (or none) per finger, was knocked out of the hand on the next step (put_dishes_away
    lost plate_a so at D0: 0.86 m from the palm one step after such a restore)."""
    with make_backend(name, spec, BackendConfig(grasp_mode="physical")) as sim:

        def run(move: bool) -> list[np.ndarray]:
            sim.load_scene(scene)
            actions = _grasp_and_lift(sim, spec, kin)
            out = []
            for k in (30, 45):  # squeezing, lifting
                out += _trajectory(sim, actions[len(out):k])
                with sim.state_saver():
                    if move:
                        q = sim.joint_positions()
                        q[spec.group_indices("base")] += (1.0, 0.5, 0.3)
                        sim.set_robot_q(q)
            out += _trajectory(sim, actions[len(out):])
            assert sim.held_object("left") == "cup"
            return out

        still, moved = run(False), run(True)
        assert np.abs(np.array(still) - np.array(moved)).max() < 1e-6


@pytest.mark.parametrize("grasp_mode", GRASP_MODES)
def test_an_exact_restore_repeats_the_run_from_any_save_point(request, name, spec, scene, kin, grasp_mode):
    """Where restores are exact, a state saved while the hand still approaches the cup (step 5 of
    the grasp and lift) repeats the rest of the run bit for bit."""
    if name == "sapien":
        request.applymarker(pytest.mark.xfail(strict=True, reason=(
            "a run restored from before the fingers touch the cup is 0.7 mm (physical) and 0.7 mm (assisted) "
            "off once they do; from step 0 or once the cup is squeezed (step 20 on) it repeats. Not traced; "
            "presumably contact state PhysX builds at first touch that pack() does not hold")))
    with make_backend(name, spec, BackendConfig(grasp_mode=grasp_mode)) as sim:
        if not sim.exact_restore:
            pytest.skip(f"{name} restores only approximately (exact_restore False)")
        sim.load_scene(scene)
        actions = _grasp_and_lift(sim, spec, kin)
        _trajectory(sim, actions[:5])
        before = sim.save_state()
        rest = _trajectory(sim, actions[5:])
        sim.restore_state(before)
        assert all(np.array_equal(a, b) for a, b in zip(rest, _trajectory(sim, actions[5:])))


def test_state_saver_restores_the_world(sim):
    before = sim.object_pose("cup")
    with sim.state_saver():
        sim.set_object_pose("cup", T_from_xyz_rpy((0.0, 0.0, 2.0)))
        hold(sim, sim.joint_positions(), (-1, -1), 5)
    assert np.array_equal(sim.object_pose("cup"), before)


# ---------------------------------------------------------------- grasping
@pytest.mark.parametrize("grasp_mode", GRASP_MODES)
def test_scripted_side_grasp_lifts_the_cup(name, spec, scene, kin, grasp_mode):
    with make_backend(name, spec, BackendConfig(grasp_mode=grasp_mode)) as sim:
        assert isinstance(sim, {"pybullet": PyBulletBackend, "sapien": SapienBackend}.get(name, SimBackend))
        sim.load_scene(scene)
        z0, (q_high, q_pre, q_grasp, q_lift) = side_grasp_plan(sim, kin)
        move(sim, sim.joint_positions(), q_high, (-1, -1))
        move(sim, q_high, q_pre, (-1, -1))
        move(sim, q_pre, q_grasp, (-1, -1), min_s=1.0)
        assert sim.held_object("left") is None
        hold(sim, q_grasp, (1, -1), 30)
        assert sim.held_object("left") == "cup"
        move(sim, q_grasp, q_lift, (1, -1), min_s=1.5)
        hold(sim, q_lift, (1, -1), 30)
        T_cup = sim.object_pose("cup")
        assert T_cup[2, 3] - z0 >= 0.10
        assert T_cup[2, 2] > math.cos(math.radians(10))  # still upright in the hand
        assert sim.held_object("left") == "cup" and sim.held_object("right") is None
        assert sim.gripper_width("left") > 0.07  # on the cup, not closed on nothing
        if grasp_mode == "physical":  # friction carries the cup: the fingers squeeze with the gripper's force
            for finger in spec.arms["left"].finger_links:
                squeeze = sum(c.normal_force for c in sim.contacts(spec.name, "cup") if c.link_a == finger)
                assert squeeze == pytest.approx(spec.gripper.max_force, rel=tol(name).squeeze_rel), finger
        else:  # the constraint carries it: the fingers hold where they closed, not pushing into its wall
            width = sim.gripper_width("left")
            hold(sim, q_lift, (1, -1), 300)
            assert sim.gripper_width("left") == pytest.approx(width, abs=1e-3)
        hold(sim, q_lift, (-1, -1), 30)  # open: the cup falls back to the table
        assert sim.held_object("left") is None
        assert sim.object_pose("cup")[2, 3] < z0 + 0.05


def test_fingers_stay_within_limits_when_the_squeezed_object_vanishes(name, spec, scene, kin):
    with make_backend(name, spec) as sim:
        sim.load_scene(scene)
        _, (_, _, q_grasp, _) = side_grasp_plan(sim, kin)
        sim.set_robot_q(q_grasp)
        hold(sim, q_grasp, (1, -1), 10)
        assert sim.held_object("left") == "cup"
        sim.set_object_pose("cup", T_from_xyz_rpy((2.5, -2.5, 0.0)))
        lower, upper = spec.limits(spec.arms["left"].gripper_joints)
        fingers = [spec.joint_names.index(j) for j in spec.arms["left"].gripper_joints]
        for _ in range(20):  # 0.67 s: at the URDF finger speed, 0.3 s from the cup's width to closed
            sim.step(spec.action_from_q(q_grasp, (1, -1)))
            q = sim.joint_positions()[fingers]
            assert np.all(q >= lower - 2e-3) and np.all(q <= upper + 2e-3)
        assert sim.gripper_width("left") == pytest.approx(2 * spec.gripper.closed, abs=5e-3)


# ---------------------------------------------------------------- bad input
def test_every_backend_names_its_renderer(sim):
    assert sim.renderer in ("pybullet_tiny", "pybullet_mirror", "sapien")


def test_an_unbuildable_shape_names_the_body_and_the_shape(name, spec, scene):
    bad = BodySpec("odd_cup", "cup", (Shape("box", (0.1, 0.1, 0.1)), Shape("cylinder", (0.0, 0.1))), np.eye(4), mass=0.1)
    with make_backend(name, spec) as sim, pytest.raises(SpecError, match=r"body 'odd_cup'.*shape 1"):
        sim.load_scene(replace(scene, bodies=scene.bodies + (bad,)))


def test_sapien_missing_is_one_line_naming_the_extra(tmp_path):
    """Where SAPIEN cannot be imported, choosing it says which extra to install, in one line."""
    import subprocess
    import sys

    code = ("import sys; sys.modules['sapien'] = None\n"
            "from momagen.errors import MomagenError\n"
            "from momagen.sim_backends import make_backend\n"
            "from momagen.world.robot import load_robot\n"
            "try:\n    make_backend('sapien', load_robot('r1'))\n"
            "except MomagenError as exc:\n    print(exc)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         cwd=Path(__file__).resolve().parents[1])
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1 and "pip install -e .[sapien]" in lines[0], (out.stdout, out.stderr)
