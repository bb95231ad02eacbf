"""Tests of momagen.tamp.visibility against the PyBullet renderer on the real R1 robot: surface
sampling, frustum maths vs. rendered segmentation, ray-cast visible fraction vs. pixels (visible,
hidden, half hidden), the navigation-visibility estimator vs. the paper's metric on a driven path
in the apartment (the soft gaze along a base path is tests/test_gaze.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from momagen.errors import MomagenError
from momagen.io.demos import load_demo, scene_from_data
from momagen.sim_backends import make_backend
from momagen.tamp.visibility import (
    body_corners,
    in_frustum,
    navigation_visibility,
    navigation_visibility_frames,
    navigation_visibility_raycast,
    navigation_visibility_raycast_frames,
    object_surface_points,
    project,
    recorded_navigation_visibility,
    segmentation_pixels,
    segmentation_visible,
    shows_object,
    sightlines,
    transform_points,
    visible_fraction,
    visible_mask,
)
from momagen.taskspec.task import available_tasks, load_task
from momagen.world.assets import build_body
from momagen.world.bodies import BodySpec, Shape
from momagen.world.geometry import T_from_xyz_rpy, T_look_at, make_T
from momagen.world.scene import SceneSpec

W = H = 128
TARGET_XYZ = (1.5, 0.0, 1.0)
EYE = (0.0, 0.0, 1.0)
HIDDEN_M = (0.0, 0.0, -5.0)  # where the occluding screen waits when not in use (under the floor)


@pytest.fixture(scope="module")
def cam(spec):
    return spec.cameras[spec.head_camera]


def _target() -> BodySpec:
    """A static box with a cylinder and a sphere on it, so that every primitive kind is sampled."""
    shapes = (Shape("box", (0.12, 0.2, 0.12)),
              Shape("cylinder", (0.04, 0.1), T_from_xyz_rpy((0.0, 0.05, 0.11))),
              Shape("sphere", (0.04,), T_from_xyz_rpy((0.0, -0.05, 0.1))))
    return BodySpec("target", "custom", shapes, make_T(TARGET_XYZ), category="object")


@pytest.fixture(scope="module")
def sim(spec):
    """An empty room: the robot far behind the free test camera, a target ahead and a movable screen."""
    bodies = (build_body("floor", "floor", np.eye(4), {"size": [10.0, 10.0]}), _target(),
              BodySpec("screen", "custom", (Shape("box", (0.05, 1.0, 1.0)),), make_T(HIDDEN_M), category="obstacle"))
    with make_backend("pybullet", spec) as backend:
        backend.load_scene(SceneSpec(bodies, (-3.0, 0.0, math.pi)))
        backend.save_state()  # a save refreshes the collision broadphase that ray casts read
        yield backend


def _screen(sim, y_edge: float | None) -> None:
    """Put the screen between the camera and the target with its +y edge at ``y_edge`` (None: away)."""
    T = make_T(HIDDEN_M) if y_edge is None else make_T((0.9, y_edge - 0.5, 1.0))
    sim.set_object_pose("screen", T)
    sim.save_state()


def _points(sim, n: int = 400, seed: int = 0) -> np.ndarray:
    return transform_points(sim.object_pose("target"), object_surface_points(sim.scene.body("target"), n,
                                                                              np.random.default_rng(seed)))


def _view(sim, cam, T_world_camera):
    return sim.render_view(T_world_camera, cam.fov_y_deg, W, H, cam.near, cam.far)


def test_sightlines_are_blocked_by_the_screen_only_where_it_stands(sim):
    eyes = np.array([EYE, (0.0, 1.5, 1.0), (0.0, -1.5, 1.0)])
    oid = sim.object_id("target")
    try:
        _screen(sim, None)
        assert sightlines(sim, eyes, _points(sim, 64), oid).tolist() == [True, True, True]
        _screen(sim, 0.3)  # covers y in [-0.7, 0.3] at x = 0.9: the straight view, and the view from -y
        assert sightlines(sim, eyes, _points(sim, 64), oid).tolist() == [False, True, False]
    finally:
        _screen(sim, None)


# ---------------------------------------------------------------------------------------------- surfaces
def test_surface_points_lie_on_the_shapes_area_weighted_and_seeded():
    body = _target()
    pts = object_surface_points(body, 3000, np.random.default_rng(1))
    assert pts.shape == (3000, 3)
    np.testing.assert_array_equal(pts, object_surface_points(body, 3000, np.random.default_rng(1)))
    assert not np.array_equal(pts, object_surface_points(body, 3000, np.random.default_rng(2)))
    box, cyl, sph = body.shapes
    on_box = np.isclose(np.abs(pts), np.array(box.size) / 2, atol=1e-9).any(axis=1) & np.all(
        np.abs(pts) <= np.array(box.size) / 2 + 1e-9, axis=1)
    local = pts - cyl.T_body_shape[:3, 3]
    r = np.hypot(local[:, 0], local[:, 1])
    on_cyl = ((np.isclose(r, 0.04) & (np.abs(local[:, 2]) <= 0.05 + 1e-9))
              | (np.isclose(np.abs(local[:, 2]), 0.05) & (r <= 0.04 + 1e-9)))
    on_sph = np.isclose(np.linalg.norm(pts - sph.T_body_shape[:3, 3], axis=1), 0.04)
    assert np.all(on_box | on_cyl | on_sph)
    areas = np.array([2 * (0.12 * 0.2 + 0.2 * 0.12 + 0.12 * 0.12), 2 * math.pi * 0.04 * (0.04 + 0.1), 4 * math.pi * 0.04**2])
    share = np.array([on_box.mean(), (on_cyl & ~on_box).mean(), (on_sph & ~on_box & ~on_cyl).mean()])
    np.testing.assert_allclose(share, areas / areas.sum(), atol=0.04)


# ---------------------------------------------------------------------------------------------- frustum
def test_frustum_conventions():
    K = np.array([[100.0, 0, 64], [0, 100.0, 64], [0, 0, 1]])
    T = np.eye(4)
    pts = np.array([[1.0, 0, 0], [1.0, 0.2, 0], [1.0, 0, 0.2], [-1.0, 0, 0], [20.0, 0, 0], [0.01, 0, 0],
                    [1.0, -0.63, 0], [1.0, -0.65, 0]])
    uv, depth = project(pts, T, K)
    np.testing.assert_allclose(uv[0], (64, 64))
    assert uv[1, 0] < 64 and uv[2, 1] < 64  # left is -u, up is -v
    np.testing.assert_allclose(depth[:3], 1.0)
    mask = in_frustum(pts, T, K, 128, 128, 0.05, 10.0)
    np.testing.assert_array_equal(mask, [True, True, True, False, False, False, True, False])


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.0, 0.35, 0.25), (0.3, -0.4, -0.3)])
def test_projected_points_land_on_the_objects_pixels(sim, cam, offset):
    """A tilted camera looks past the target so that it lands off-centre (left/up, right/down)."""
    _screen(sim, None)
    T_world_camera = T_look_at((0.2, 0.3, 1.3), np.add(TARGET_XYZ, offset))
    image = _view(sim, cam, T_world_camera)
    oid = sim.object_id("target")
    pts = _points(sim)
    K = cam.intrinsics(W, H)
    np.testing.assert_allclose(image.K, K)
    uv, _ = project(pts, T_world_camera, K)
    mask = in_frustum(pts, T_world_camera, K, W, H, cam.near, cam.far)
    # Points whose own surface is hit by the camera ray are in front: their pixel must be the target's.
    eye = T_world_camera[:3, 3]
    d = (pts - eye) / np.linalg.norm(pts - eye, axis=1, keepdims=True)
    hits = sim.ray_cast(eye + cam.near * d, pts + 0.01 * d)
    front = mask & (np.linalg.norm(hits.position - pts, axis=1) < 2e-3)
    assert front.sum() > 50
    cols, rows = np.floor(uv[front]).astype(int).T
    seg = image.segmentation == oid
    # The rasteriser drops some pixels of faces seen edge-on: exact for most points, within a pixel for all.
    assert np.mean(seg[rows, cols]) > 0.85
    padded = np.pad(seg, 1)
    near = np.any([padded[1 + dr: 1 + dr + H, 1 + dc: 1 + dc + W] for dr in (-1, 0, 1) for dc in (-1, 0, 1)], axis=0)
    assert np.all(near[rows, cols])
    # and the object's pixels are where its points project (bounding boxes agree to a few pixels)
    r, c = np.nonzero(image.segmentation == oid)
    assert abs(c.min() - uv[mask, 0].min()) < 3 and abs(c.max() - uv[mask, 0].max()) < 3
    assert abs(r.min() - uv[mask, 1].min()) < 3 and abs(r.max() - uv[mask, 1].max()) < 3


# ---------------------------------------------------------------------------------------------- occlusion
@pytest.mark.parametrize("case", ["visible", "hidden", "half", "behind"])
def test_visible_fraction_agrees_with_segmentation(sim, cam, case):
    _screen(sim, {"visible": None, "hidden": 0.6, "half": 0.0, "behind": None}[case])
    T_world_camera = T_look_at(EYE, (-1.0, 0.0, 1.0) if case == "behind" else TARGET_XYZ)
    oid = sim.object_id("target")
    pts = _points(sim)
    fraction = visible_fraction(sim, cam, T_world_camera, pts, oid, W, H)
    image = _view(sim, cam, T_world_camera)
    pixels = segmentation_pixels(image, oid)
    if case == "visible":
        assert fraction > 0.97 and pixels > 100 and segmentation_visible(image, oid)
    elif case in ("hidden", "behind"):
        assert fraction == 0.0 and pixels == 0 and not segmentation_visible(image, oid)
    else:
        mask = visible_mask(sim, cam, T_world_camera, pts, oid, W, H)
        assert np.all(pts[mask, 1] > -0.01)  # what is still seen is the uncovered (+y) half
        _screen(sim, None)
        full = segmentation_pixels(_view(sim, cam, T_world_camera), oid)
        assert 0.25 < fraction < 0.75 and 0 < pixels < full
        assert abs(fraction - pixels / full) < 0.2


# ---------------------------------------------------------------------------------------------- navigation
def _drive(spec) -> np.ndarray:
    """Start facing away from the cup, turn towards it, drive behind a screen that hides it, arrive."""
    cup = np.array([1.85, -1.6])
    q0 = spec.keyframe_q("canonical", (0.0, 0.0, math.pi))
    heading = lambda xy: math.atan2(cup[1] - xy[1], cup[0] - xy[0])
    keys = [(0.0, 0.0, math.pi), (0.0, 0.0, heading((0.0, 0.0))), (0.8, -0.2, heading((0.8, -0.2))), (1.2, -1.8, 0.3)]
    path = []
    for a, b in zip(keys[:-1], keys[1:]):
        for s in np.linspace(0.0, 1.0, 25, endpoint=False):
            q = q0.copy()
            q[spec.group_indices("base")] = np.add(a, s * np.subtract(b, a))
            path.append(q)
    return np.array(path)


SCREEN_XY_YAW = (1.3, -0.87, 0.64)  # 0.2 m wide, across the line of sight from (0.8, -0.2) to the cup


def test_raycast_navigation_visibility_agrees_with_the_segmentation_metric(spec, kin):
    task = load_task("pick_cup")
    x, y, yaw = SCREEN_XY_YAW
    screen = build_body("screen", "wall", T_from_xyz_rpy((x, y, 0.0), (0.0, 0.0, yaw)), {"size": [0.2, 0.05, 2.0]})
    scene = replace(task.scene, bodies=task.scene.bodies + (screen,))
    q_path = _drive(spec)
    with make_backend("pybullet", spec) as sim:
        sim.load_scene(scene)
        before = sim.save_state()
        index, seen = navigation_visibility_frames(sim, spec, q_path, "cup", every=2, width=W, height=H)
        index_rc, fractions = navigation_visibility_raycast_frames(sim, spec, q_path, "cup", np.random.default_rng(0),
                                                                   every=2)
        np.testing.assert_array_equal(index, index_rc)
        agreement = float(np.mean(seen == (fractions > 0)))
        assert 0.2 < seen.mean() < 0.9, "the path must mix visible and hidden frames"
        assert agreement >= 0.9, f"ray-cast and segmentation agree on {agreement:.0%} of {len(index)} frames"
        metric, n_rendered = navigation_visibility(sim, spec, q_path, "cup", every=2, width=W, height=H)
        estimate, n_cast = navigation_visibility_raycast(sim, spec, q_path, "cup", np.random.default_rng(0), every=2)
        assert n_rendered == n_cast == math.ceil(len(q_path) / 2)
        assert metric == pytest.approx(seen.mean()) and abs(metric - estimate) <= 0.1
        np.testing.assert_allclose(sim.joint_positions(), before.q, atol=1e-9)  # the saver put the robot back


def test_a_window_renders_the_same_pixels_as_the_whole_image(sim, cam):
    T = T_look_at(EYE, TARGET_XYZ)
    whole = _view(sim, cam, T)
    for r, c, h, w in [(0, 0, H, W), (40, 50, 30, 41), (H - 5, W - 7, 5, 7), (64, 0, 1, W)]:
        part = sim.render_view(T, cam.fov_y_deg, W, H, cam.near, cam.far, (r, c, h, w))
        assert np.array_equal(part.segmentation, whole.segmentation[r:r + h, c:c + w])
        np.testing.assert_allclose(part.depth_m, whole.depth_m[r:r + h, c:c + w], rtol=0, atol=1e-3)  # float noise
        np.testing.assert_allclose(part.K[:2, 2], whole.K[:2, 2] - [c, r])
    assert segmentation_pixels(whole, sim.object_id("target")) > 0  # the window above cuts through the target
    with pytest.raises(MomagenError, match="window"):
        sim.render_view(T, cam.fov_y_deg, W, H, cam.near, cam.far, (0, 0, H + 1, W))


@pytest.mark.parametrize("task_name", available_tasks())
def test_the_windowed_test_answers_as_the_whole_image_on_every_shipped_task(task_name):
    """The navigation metric renders only the target's window (:func:`shows_object`): along each
    task's source demo, every object, the answer is the whole eyes image's, and the recorded-state
    metric gives the same frames."""
    task = load_task(task_name)
    demo = load_demo(task.source_demo)
    spec = task.robot
    steps = list(range(0, demo.num_steps, 60))
    with make_backend("pybullet", spec, task.backend_config()) as sim:
        sim.load_scene(scene_from_data(demo.scene))
        whole: dict[str, list[bool]] = {name: [] for name in demo.object_names}
        for t in steps:
            sim.set_robot_q(demo.obs.q[t])
            for name, poses in demo.obs.object_poses.items():
                sim.set_object_pose(name, make_T(poses[t][:3], poses[t][3:7]))
            for name in demo.object_names:
                expected = segmentation_visible(sim.render(spec.head_camera), sim.object_id(name))
                assert shows_object(sim, spec, name, body_corners(sim.scene.body(name))) == expected, (t, name)
                whole[name].append(expected)
        answers = [a for v in whole.values() for a in v]
        assert any(answers) and not all(answers)  # both answers occur: the comparison is not vacuous
        target = max(whole, key=lambda n: sum(whole[n]))
        assert recorded_navigation_visibility(sim, spec, demo.obs.q, demo.obs.object_poses,
                                              dict.fromkeys(steps, target)) == whole[target]
