"""Domain randomisation: level specs, and scenes sampled over 50 seeds per task and level.

The geometric checks here recompute everything from the sampled scenes with python-fcl and the
surface frames, independently of the sampler's own bookkeeping.
"""

from __future__ import annotations

import copy
import math
from dataclasses import replace

import fcl
import numpy as np
import pytest

from momagen.errors import MomagenError, SpecError, UnknownNameError
from momagen.sim_backends import make_backend
from momagen.taskspec.levels import LEVELS, ObjectPlacement, validate_randomization
from momagen.taskspec.randomize import (
    LIFT_M,
    SETTLE_S,
    SETTLE_TOLERANCE_M,
    TASK_OBJECT_MARGIN_M,
    FloorGrid,
    RandomizationError,
    Rejection,
    SceneSample,
    SceneSampler,
    sample_scene,
)
from momagen.taskspec.task import available_tasks, load_task
from momagen.world.assets import body_surfaces, build_body
from momagen.world.bodies import BodySpec
from momagen.world.geometry import T_from_xyz_rpy, T_inv, wrap_angle, yaw_of
from momagen.world.scene import SceneSpec

TASKS = available_tasks()
SEEDS = range(50)
SETTLE_SEEDS = range(10)
CASES = [(t, lv) for t in TASKS for lv in LEVELS]
TOL = 1e-9


@pytest.fixture(scope="module")
def tasks():
    return {name: load_task(name) for name in TASKS}


@pytest.fixture(scope="module")
def samplers(tasks):
    return {(t, lv): SceneSampler(tasks[t], lv) for t, lv in CASES}


@pytest.fixture(scope="module")
def samples(samplers):
    """(task, level) -> one sample per seed of SEEDS, not settled."""
    return {case: [s.sample(np.random.default_rng(seed)) for seed in SEEDS] for case, s in samplers.items()}


@pytest.fixture(scope="module")
def backend(tasks):
    sim = make_backend("pybullet", next(iter(tasks.values())).robot)
    yield sim
    sim.close()


# --- helpers --------------------------------------------------------------------------------------

def shapes_world(body: BodySpec) -> list[tuple[fcl.CollisionObject, np.ndarray, np.ndarray]]:
    """(fcl object, world AABB lo, hi) of every colliding shape."""
    out = []
    for s in body.shapes:
        if not s.collide:
            continue
        T = body.T_world_body @ s.T_body_shape
        if s.kind == "box":
            geom, half, rad = fcl.Box(*s.size), np.asarray(s.size) / 2, 0.0
        elif s.kind == "cylinder":
            geom, half, rad = fcl.Cylinder(*s.size), np.array([s.size[0], s.size[0], s.size[1] / 2]), 0.0
        else:
            geom, half, rad = fcl.Sphere(s.size[0]), np.zeros(3), s.size[0]
        e = np.abs(T[:3, :3]) @ half + rad
        out.append((fcl.CollisionObject(geom, fcl.Transform(T[:3, :3], T[:3, 3])), T[:3, 3] - e, T[:3, 3] + e))
    return out


def signed_distance(a: BodySpec, b: BodySpec, horizon_m: float = 0.05) -> float:
    """Minimum signed distance (m) between two bodies' shapes, or ``horizon_m`` if they are further."""
    return _signed_distance(shapes_world(a), shapes_world(b), horizon_m)


def _signed_distance(sa: list, sb: list, horizon_m: float = 0.05) -> float:
    la, ha = np.min([s[1] for s in sa], 0), np.max([s[2] for s in sa], 0)
    lb, hb = np.min([s[1] for s in sb], 0), np.max([s[2] for s in sb], 0)
    if np.any(la - horizon_m > hb) or np.any(lb - horizon_m > ha):
        return horizon_m
    best = horizon_m
    req = fcl.DistanceRequest(enable_signed_distance=True)
    for oa, la, ha in sa:
        for ob, lb, hb in sb:
            if np.all(la - horizon_m <= hb) and np.all(lb - horizon_m <= ha):
                best = min(best, fcl.distance(oa, ob, req, fcl.DistanceResult()))
    return best


def is_floor(body: BodySpec) -> bool:
    return body.kind == "floor"


def surface_frame(scene: SceneSpec, support: str, surface: str) -> tuple[np.ndarray, tuple[float, float]]:
    body = scene.body(support)
    s = body_surfaces(body)[surface]
    return body.T_world_body @ s.T_body_surface, s.half_extents


def footprint_in(body: BodySpec, T_world_frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """xy bounding rectangle (lo, hi) of a body's colliding shapes in a frame (upright cylinders as discs)."""
    T = T_inv(T_world_frame) @ body.T_world_body
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for s in body.shapes:
        if not s.collide:
            continue
        Ts = T @ s.T_body_shape
        if s.kind == "box":
            corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * np.asarray(s.size) / 2
            p = (corners @ Ts[:3, :3].T + Ts[:3, 3])[:, :2]
            lo, hi = np.minimum(lo, p.min(0)), np.maximum(hi, p.max(0))
        else:
            assert s.kind == "sphere" or abs(Ts[2, 2]) > 1 - 1e-9
            lo, hi = np.minimum(lo, Ts[:2, 3] - s.size[0]), np.maximum(hi, Ts[:2, 3] + s.size[0])
    return lo, hi


def dynamic(scene: SceneSpec) -> list[BodySpec]:
    return [b for b in scene.bodies if not b.is_static]


def max_motion(before: SceneSpec, after: SceneSpec) -> float:
    """Largest displacement (m) of a corner of a dynamic body's bounding box (in its own frame)."""
    worst = 0.0
    for b in dynamic(before):
        boxes = shapes_world(b.with_pose(np.eye(4)))
        lo, hi = np.min([lo for _, lo, _ in boxes], 0), np.max([hi for _, _, hi in boxes], 0)
        corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        d = (after.body(b.name).T_world_body - b.T_world_body) @ corners.T
        worst = max(worst, float(np.linalg.norm(d[:3], axis=0).max()))
    return worst


def settle_again(backend, robot, scene: SceneSpec) -> SceneSpec:
    backend.load_scene(scene)
    action = robot.action_from_q(robot.keyframe_q(scene.robot_keyframe, scene.robot_base_xyyaw))
    for _ in range(round(SETTLE_S / backend.control_dt)):
        backend.step(action)
    return replace(scene, bodies=tuple(b if b.is_static else b.with_pose(backend.object_pose(b.name))
                                       for b in scene.bodies))


# --- the level specs ------------------------------------------------------------------------------

def test_every_task_has_the_three_levels(tasks):
    for task in tasks.values():
        spec = task.randomization
        assert set(spec) == set(LEVELS)
        assert spec["D2"].extends == "D1" and spec["D2"].objects == spec["D1"].objects
        assert spec["D2"].floor_obstacles is not None and spec["D2"].clutter is not None
        for name, rule in spec["D0"].objects.items():
            default = task.placements[name]
            assert (rule.surface.support, rule.surface.surface) == (default.support, default.surface)
            assert rule.at == pytest.approx(default.at) and rule.shift_m > 0
        assert all(rule.shift_m is None for rule in spec["D1"].objects.values())


def _raw(tasks, name="pick_cup"):
    return copy.deepcopy(tasks[name].raw["randomization"])


BAD = [
    ("missing level", lambda r: r.pop("D1"), "randomization.D1", "required"),
    ("unknown level", lambda r: r.update(D3=r["D2"]), "randomization.D3", "D0, D1, D2"),
    ("unknown surface", lambda r: r["D1"]["objects"]["cup"].update(surface="dining_table/bottom"),
     "randomization.D1.objects.cup.surface", "no surface 'bottom'"),
    ("unknown body", lambda r: r["D1"]["objects"]["cup"].update(surface="sofa/top"),
     "randomization.D1.objects.cup.surface", "no body 'sofa'"),
    ("negative shift", lambda r: r["D0"]["objects"]["cup"].update(shift_m=-0.1),
     "randomization.D0.objects.cup.shift_m", "-0.1"),
    ("yaw out of range", lambda r: r["D0"]["objects"]["cup"].update(yaw_deg=270),
     "randomization.D0.objects.cup.yaw_deg", "[0, 180] deg"),
    ("shift and surface", lambda r: r["D0"]["objects"]["cup"].update(surface="dining_table/top"),
     "randomization.D0.objects.cup", "either shift_m"),
    ("not a task object", lambda r: r["D0"]["objects"].update(mug={"shift_m": 0.1}),
     "randomization.D0.objects.mug", "task objects: cup"),
    ("unknown extends", lambda r: r["D2"].update(extends="D5"), "randomization.D2.extends", "D0, D1"),
    ("extends cycle", lambda r: r["D1"].update(extends="D2"), "extends", "cycle"),
    ("unknown kind", lambda r: r["D2"]["floor_obstacles"].update(kinds=["chair", "sofa"]),
     "randomization.D2.floor_obstacles.kinds", "chair"),
    ("reversed count", lambda r: r["D2"]["floor_obstacles"].update(count=[3, 1]),
     "randomization.D2.floor_obstacles.count", "[3, 1]"),
    ("missing distance", lambda r: r["D2"]["floor_obstacles"].pop("distance_m"),
     "randomization.D2.floor_obstacles.distance_m", "required"),
    ("near not an object", lambda r: r["D2"]["clutter"].update(near="dining_table"),
     "randomization.D2.clutter.near", "cup"),
    ("unknown clutter field", lambda r: r["D2"]["clutter"].update(radius=0.3),
     "randomization.D2.clutter.radius", "within_m"),
    ("not a mapping", lambda r: r.update(D0=[1, 2]), "randomization.D0", "expected a mapping"),
]


@pytest.mark.parametrize("case", BAD, ids=[b[0] for b in BAD])
def test_bad_randomization_names_the_field(tasks, case):
    _, mutate, fld, words = case
    raw = _raw(tasks)
    mutate(raw)
    task = tasks["pick_cup"]
    with pytest.raises(SpecError) as err:
        validate_randomization(raw, task.scene, task.objects, task.path)
    assert fld in err.value.field and words in str(err.value)


def test_an_object_that_cannot_fit_is_a_spec_error(tasks):
    """A frying pan whose handle overhangs the countertop's placement rectangle at its default pose:
    a D0 with no freedom at all cannot keep it on its surface."""
    task = tasks["clean_frying_pan"]
    body = task.scene.body("frying_pan")
    surface = task.scene.body("countertop").T_world_body
    overhanging = body.with_pose(surface @ T_from_xyz_rpy((0.0, -0.12, 0.9), (0.0, 0.0, -np.pi / 2)))
    scene = task.scene.replace_body(overhanging)
    raw = copy.deepcopy(task.raw["randomization"])
    raw["D0"]["objects"]["frying_pan"] = {"shift_m": 0.0, "yaw_deg": 0}
    with pytest.raises(SpecError, match="does not fit on countertop/top") as err:
        validate_randomization(raw, scene, task.objects, task.path)
    assert err.value.field == "randomization.D0.objects.frying_pan"


# --- bounds ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("task_name,level", CASES)
def test_bounds_respected(tasks, samples, task_name, level):
    task = tasks[task_name]
    spec = task.randomization[level]
    for sample in samples[task_name, level]:
        scene = sample.scene
        for name in task.objects:
            body = scene.body(name)
            if name not in spec.objects:  # no rule: exactly where the task puts it
                assert np.array_equal(body.T_world_body, task.scene.body(name).T_world_body)
                continue
            rule, default = spec.objects[name], task.placements[name]
            T_ws, half = surface_frame(scene, rule.surface.support, rule.surface.surface)
            T = T_inv(T_ws) @ body.T_world_body
            assert T[2, 3] == pytest.approx(LIFT_M, abs=1e-9) and T[2, 2] == pytest.approx(1.0)
            lo, hi = footprint_in(body, T_ws)
            assert np.all(lo >= -np.asarray(half) - TOL) and np.all(hi <= np.asarray(half) + TOL), (name, lo, hi)
            yaw_offset = float(wrap_angle(yaw_of(T) - default.yaw_rad))
            assert abs(yaw_offset) <= rule.yaw_range_rad + 1e-9
            if level == "D0":
                assert (rule.surface.support, rule.surface.surface) == (default.support, default.surface)
                assert np.all(np.abs(T[:2, 3] - np.asarray(default.at)) <= rule.shift_m + TOL)
            placement = sample.placements[name]
            assert isinstance(placement, ObjectPlacement) and placement.at == pytest.approx(T[:2, 3])


def test_d1_covers_the_surface(samples, tasks):
    """D1 is not D0 in disguise: over 50 seeds the cup uses most of the table and turns all round."""
    at = np.array([s.placements["cup"].at for s in samples["pick_cup", "D1"]])
    yaw = np.array([s.placements["cup"].yaw_rad for s in samples["pick_cup", "D1"]])
    half = tasks["pick_cup"].randomization["D1"].objects["cup"].surface.half_extents
    assert np.all(at.max(0) - at.min(0) > 1.5 * (np.asarray(half) - 0.1))  # the cup's footprint is 0.07 m
    assert yaw.max() - yaw.min() > math.radians(300)


# --- interpenetration -----------------------------------------------------------------------------

def _check_no_interpenetration(scene: SceneSpec, tolerance_m: float = 1e-3) -> None:
    """Every dynamic body against every other body but the floor: signed distance >= -tolerance."""
    dyn = [(b.name, shapes_world(b)) for b in dynamic(scene)]
    static = [(b.name, shapes_world(b)) for b in scene.bodies if b.is_static and not is_floor(b)]
    for i, (a, sa) in enumerate(dyn):
        for b, sb in dyn[i + 1:] + static:
            d = _signed_distance(sa, sb)
            assert d >= -tolerance_m, f"{a} and {b} interpenetrate by {-1000 * d:.2f} mm"


@pytest.mark.parametrize("task_name,level", CASES)
def test_no_interpenetration(samples, task_name, level):
    for sample in samples[task_name, level]:
        _check_no_interpenetration(sample.scene)


# --- D2 obstacles and clutter ---------------------------------------------------------------------

@pytest.mark.parametrize("task_name", TASKS)
def test_d2_obstacles_present_and_robot_has_room(tasks, samplers, samples, task_name):
    task = tasks[task_name]
    spec = task.randomization["D2"]
    fo, cl = spec.floor_obstacles, spec.clutter
    sampler = samplers[task_name, "D2"]
    for sample in samples[task_name, "D2"]:
        scene = sample.scene
        assert fo.count[0] <= len(sample.obstacles) <= fo.count[1]
        assert cl.count[0] <= len(sample.clutter) <= cl.count[1]
        near_xy = scene.body(fo.near).T_world_body[:2, 3]
        for name in sample.obstacles:
            body = scene.body(name)
            assert body.kind in fo.kinds and not body.is_static
            lowest = min(lo[2] for _, lo, _ in shapes_world(body))
            assert lowest == pytest.approx(LIFT_M, abs=1e-6)  # on the floor (top at z = 0)
            offset = np.abs(body.T_world_body[:2, 3] - near_xy).max()
            assert fo.distance_m[0] - TOL <= offset <= fo.distance_m[1] + TOL
        near = sample.placements[cl.near]
        T_ws, half = surface_frame(scene, near.surface.support, near.surface.surface)
        for name in sample.clutter:
            body = scene.body(name)
            assert body.kind in cl.kinds
            T = T_inv(T_ws) @ body.T_world_body
            assert T[2, 3] == pytest.approx(LIFT_M, abs=1e-9)
            assert np.all(np.abs(T[:2, 3] - np.asarray(near.at)) <= cl.within_m + TOL)
            lo, hi = footprint_in(body, T_ws)
            assert np.all(lo >= -np.asarray(half) - TOL) and np.all(hi <= np.asarray(half) + TOL)
            for obj in task.objects:
                assert signed_distance(body, scene.body(obj)) >= TASK_OBJECT_MARGIN_M - 1e-6
        assert sampler.base_reachable(scene)


def test_d2_obstacle_kinds_and_counts_vary(samples):
    runs = [s for t in TASKS for s in samples[t, "D2"]]
    kinds = {s.scene.body(n).kind for s in runs for n in s.obstacles}
    counts = {len(s.obstacles) for s in runs}
    assert kinds == {"chair", "box", "plant_pot", "bin"} and counts == {1, 2, 3, 4}


def _room_with_fence(task, gap_m: float) -> SceneSpec:
    """The task's scene with a fence of static boxes across the room at x = 1 m, open over ``gap_m``
    around y = 0."""
    fence = []
    for k, (y0, y1) in enumerate([(-3.0, -gap_m / 2), (gap_m / 2, 3.0)]):
        fence.append(build_body(f"fence_{k}", "box", T_from_xyz_rpy((1.0, (y0 + y1) / 2, 0.0)),
                                {"size": [0.1, y1 - y0, 1.0], "mass": 0.0}))
    return replace(task.scene, bodies=task.scene.bodies + tuple(fence))


@pytest.mark.parametrize("gap_m,passable", [(1.2, True), (0.95, True), (0.8, False), (0.0, False)])
def test_floor_grid_passes_a_gap_only_if_the_base_fits(tasks, gap_m, passable):
    """A fence at x = 1 m: the base (disc of 0.38 + 0.05 m) crosses an opening only if it fits."""
    grid = FloorGrid(_room_with_fence(tasks["pick_cup"], gap_m), 0.43)
    assert grid.reachable((0.0, 0.0), [(2.0, 0.0)], 0.2) is passable
    assert grid.reachable((0.0, 0.0), [(-2.0, 0.0)], 0.2)


def test_base_reachable_fails_when_the_robot_is_boxed_in(tasks, samplers):
    task, sampler = tasks["pick_cup"], samplers["pick_cup", "D2"]
    ring = tuple(build_body(f"crate_{k}", "box", T_from_xyz_rpy((0.8 * math.cos(a), 0.8 * math.sin(a), 0.0),
                                                               (0.0, 0.0, a)), {"size": [0.3, 0.8, 0.5]})
                 for k, a in enumerate(np.linspace(0, 2 * math.pi, 8, endpoint=False)))
    assert sampler.base_reachable(task.scene)
    assert not sampler.base_reachable(replace(task.scene, bodies=task.scene.bodies + ring))


# --- determinism ----------------------------------------------------------------------------------

def _same_scene(a: SceneSpec, b: SceneSpec) -> bool:
    return a.names == b.names and all(
        x.kind == y.kind and x.params == y.params and np.array_equal(x.T_world_body, y.T_world_body)
        for x, y in zip(a.bodies, b.bodies))


@pytest.mark.parametrize("task_name,level", CASES)
def test_same_seed_same_scene_and_different_seeds_differ(tasks, samples, task_name, level):
    again = sample_scene(tasks[task_name], level, np.random.default_rng(SEEDS[3]))
    assert _same_scene(again.scene, samples[task_name, level][3].scene)
    first = samples[task_name, level][0].scene
    assert not any(_same_scene(first, s.scene) for s in samples[task_name, level][1:])


# --- settling -------------------------------------------------------------------------------------

@pytest.mark.parametrize("task_name,level", CASES)
def test_stable_after_settling(tasks, samplers, samples, backend, task_name, level):
    """Sampled scenes move less than 1 cm when they settle for 0.5 s, stay put when they settle for
    another 0.5 s, and do not interpenetrate by more than 2 mm once settled (resting contacts in
    PyBullet sink about 1 mm under a heavy object such as the 0.8 kg pan)."""
    task, sampler = tasks[task_name], samplers[task_name, level]
    for seed in SETTLE_SEEDS:
        sample = samples[task_name, level][seed]
        settled = sampler.settle(sample, backend)
        assert isinstance(settled, SceneSample), settled
        assert max_motion(sample.scene, settled.scene) == pytest.approx(settled.settle_motion_m)
        assert settled.settle_motion_m <= SETTLE_TOLERANCE_M
        assert max_motion(settled.scene, settle_again(backend, task.robot, settled.scene)) <= SETTLE_TOLERANCE_M
        _check_no_interpenetration(settled.scene, tolerance_m=2e-3)


def test_settling_is_deterministic(tasks, backend):
    a = sample_scene(tasks["clean_frying_pan"], "D2", np.random.default_rng(5), backend=backend)
    b = sample_scene(tasks["clean_frying_pan"], "D2", np.random.default_rng(5), backend=backend)
    assert a.settle_motion_m is not None and a.settle_motion_m <= SETTLE_TOLERANCE_M
    assert _same_scene(a.scene, b.scene) and a.settle_motion_m == b.settle_motion_m


def test_settling_rejects_an_object_that_falls(tasks, samplers, backend):
    """A cup standing half off the table edge tips over: the sample is rejected as unstable."""
    task, sampler = tasks["pick_cup"], samplers["pick_cup", "D0"]
    T_ws, half = surface_frame(task.scene, "dining_table", "top")
    edge = T_ws @ T_from_xyz_rpy((half[0] + 0.03 + 0.03, 0.0, LIFT_M))  # 3 cm margin + 3 cm beyond the edge
    scene = task.scene.replace_body(task.scene.body("cup").with_pose(edge))
    result = sampler.settle(SceneSample(scene, task.name, "D0", {}), backend)
    assert isinstance(result, Rejection) and result.reason == "unstable" and "cup" in result.detail


# --- budgets and errors ---------------------------------------------------------------------------

def test_unsatisfiable_level_fails_with_counted_reasons(tasks):
    """Four floor obstacles within 5 cm of a cup on a table can never stand on the floor."""
    task = tasks["pick_cup"]
    raw = copy.deepcopy(task.raw["randomization"])
    raw["D2"]["floor_obstacles"].update(count=[4, 4], distance_m=[0.0, 0.05])
    impossible = replace(task, randomization=validate_randomization(raw, task.scene, task.objects, task.path))
    with pytest.raises(RandomizationError, match=r"task 'pick_cup', level D2: no valid scene after 5 tries "
                                                 r"\(5 obstacle overlap\)") as err:
        sample_scene(impossible, "D2", np.random.default_rng(0), max_tries=5)
    assert err.value.rejections == {"obstacle overlap": 5} and isinstance(err.value, MomagenError)


def test_unknown_level_lists_the_levels(tasks):
    with pytest.raises(UnknownNameError, match="D0, D1, D2"):
        SceneSampler(tasks["pick_cup"], "D3")


def test_tries_and_rejections_are_reported(samples):
    for runs in samples.values():
        for s in runs:
            assert s.tries == 1 + sum(s.rejections.values())


@pytest.mark.parametrize("task_name,level", CASES)
def test_stable_after_settling_every_seed(tasks, samplers, samples, backend, task_name, level):
    """All 50 seeds settle by less than 1 cm. Once settled, resting contacts may sink up to 3 mm:
    PyBullet's contact slop under the 0.8 kg pan's 6 mm base reaches 2.1 mm over these seeds."""
    sampler = samplers[task_name, level]
    for seed in SEEDS:
        settled = sampler.settle(samples[task_name, level][seed], backend)
        assert isinstance(settled, SceneSample), settled
        assert settled.settle_motion_m <= SETTLE_TOLERANCE_M
        _check_no_interpenetration(settled.scene, tolerance_m=3e-3)
