"""Success predicates: validation of every field, and evaluation on the PyBullet backend."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from momagen.errors import SpecError
from momagen.sim_backends import BackendConfig, make_backend
from momagen.taskspec import predicates
from momagen.taskspec.dust import Dust, bristle_shape, distance_to_box, floor_height_m, sunflower_disc
from momagen.taskspec.predicates import (
    Param,
    SuccessChecker,
    available_predicates,
    checker_from_spec,
    make_checker,
    register_predicate,
    validate_success,
)
from momagen.taskspec.task import available_tasks, load_task
from momagen.world.assets import body_surfaces
from momagen.world.geometry import T_from_xyz_rpy
from momagen.world.robot import load_robot
from momagen.world.scene import SceneSpec, scene_from_dict

PATH = Path("task.yaml")


def _scene() -> SceneSpec:
    on_table = 0.75
    return scene_from_dict({
        "robot": {"base": [-1.0, -1.5, 0.0]},
        "bodies": [
            {"name": "floor", "kind": "floor", "pose": [0, 0, 0, 0], "params": {"size": [8.0, 8.0]}},
            {"name": "table", "kind": "table", "pose": [1.0, 0.0, 0.0, 0.0], "params": {"size": [1.6, 1.0]}},
            {"name": "sink", "kind": "sink", "pose": [0.0, 2.0, 0.0, 0.0]},
            {"name": "shelf", "kind": "shelf", "pose": [-2.0, 2.0, 0.0, 0.0]},
            {"name": "cup", "kind": "cup", "pose": [0.5, 0.3, on_table, 0.0]},
            {"name": "teacup", "kind": "teacup", "pose": [0.5, -0.3, on_table, 0.0]},
            {"name": "frying_pan", "kind": "frying_pan", "pose": [1.0, 0.2, on_table, 0.0]},
            {"name": "brush", "kind": "brush", "pose": [1.0, -0.3, on_table, 0.0]},
            {"name": "plate_a", "kind": "plate", "pose": [1.55, 0.25, on_table, 0.0]},
            {"name": "plate_b", "kind": "plate", "pose": [1.55, -0.25, on_table, 0.0]},
            {"name": "plate_c", "kind": "plate", "pose": [0.5, 0.0, on_table, 0.0]},
        ]})


SCENE = _scene()


@pytest.fixture(scope="module")
def backend():
    sim = make_backend("pybullet", load_robot("r1"), BackendConfig())
    sim.load_scene(SCENE)
    yield sim
    sim.close()


def _settle(sim, steps: int = 30) -> None:
    hold = sim.robot.action_from_q(sim.joint_positions())
    for _ in range(steps):
        sim.step(hold)


def _surface_pose(sim, ref: str) -> np.ndarray:
    body, surf = ref.split("/")
    return sim.object_pose(body) @ body_surfaces(sim.scene.body(body))[surf].T_body_surface


# ------------------------------------------------------------------ validation

def test_registry_lists_the_five_predicates():
    assert {"lifted", "inside", "stacked", "placed_on", "dust_removed"} <= set(available_predicates())


def test_validate_fills_defaults_and_converts_types():
    spec = validate_success({"predicate": "stacked", "objects": ["plate_c", "plate_b", "plate_a"]}, SCENE, PATH)
    assert spec == {"predicate": "stacked", "objects": ["plate_c", "plate_b", "plate_a"], "xy_tol_m": 0.05,
                    "min_dz_m": 0.005, "max_dz_m": 0.06}
    lifted = validate_success({"predicate": "lifted", "object": "cup", "height_m": 1}, SCENE, PATH)
    assert isinstance(lifted["height_m"], float)


@pytest.mark.parametrize("raw, field, words", [
    ({"predicate": "hovering", "object": "cup"}, "success.predicate", ["dust_removed", "inside", "lifted", "stacked"]),
    (yaml.safe_load("{predicate: on, object: cup}"), "success.predicate", ["boolean True", "quote it", "lifted"]),
    ("lifted", "success", ["predicate"]),
    ({"predicate": "lifted", "object": "cup"}, "success.height_m", ["required"]),
    ({"predicate": "lifted", "object": "cup", "height_m": 0.1, "speed": 2}, "success.speed", ["object", "height_m"]),
    ({"predicate": "lifted", "object": "mug", "height_m": 0.1}, "success.object", ["cup", "table"]),
    ({"predicate": "lifted", "object": "table", "height_m": 0.1}, "success.object", ["static"]),
    ({"predicate": "lifted", "object": "cup", "height_m": "high"}, "success.height_m", ["number"]),
    ({"predicate": "lifted", "object": "cup", "height_m": -0.1}, "success.height_m", ["outside"]),
    ({"predicate": "inside", "object": "teacup", "container": "sink", "depth_m": 0.2}, "success.container",
     ["body/surface"]),
    ({"predicate": "inside", "object": "teacup", "container": "sink/drain", "depth_m": 0.2}, "success.container",
     ["basin"]),
    ({"predicate": "stacked", "objects": ["plate_a"]}, "success.objects", ["two"]),
    ({"predicate": "stacked", "objects": ["plate_a", "plate_a"]}, "success.objects", ["distinct"]),
    ({"predicate": "stacked", "objects": ["plate_a", "saucer"]}, "success.objects[1]", ["plate_b"]),
    ({"predicate": "dust_removed", "object": "frying_pan", "tool": "brush", "count": 4.5, "radius_m": 0.05,
      "fraction": 0.5}, "success.count", ["integer"]),
    ({"predicate": "dust_removed", "object": "frying_pan", "tool": "brush", "count": 8, "radius_m": 0.05,
      "fraction": 1.5}, "success.fraction", ["outside"]),
    ({"predicate": "dust_removed", "object": "frying_pan", "tool": "brush", "count": 8, "radius_m": 0.5,
      "fraction": 0.5}, "success.radius_m", ["radius"]),
    ({"predicate": "dust_removed", "object": "frying_pan", "tool": "frying_pan", "count": 8, "radius_m": 0.05,
      "fraction": 0.5}, "success.tool", ["another"]),
])
def test_validation_errors_name_the_field_and_the_choices(raw, field, words):
    with pytest.raises(SpecError) as err:
        validate_success(raw, SCENE, PATH)
    assert err.value.field == field
    for w in words:
        assert w in str(err.value)


@pytest.mark.parametrize("name", available_tasks())
def test_every_shipped_task_has_a_valid_success(name):
    task = load_task(name)
    checker = make_checker(task)
    assert checker.name == task.success["predicate"]
    assert set(checker.objects) <= set(task.scene.names)


def test_a_new_predicate_is_data_driven(monkeypatch):
    monkeypatch.setattr(predicates, "PREDICATES", dict(predicates.PREDICATES))

    @register_predicate("upright")
    class Upright(SuccessChecker):
        params = {"object": Param("body", "object that must stay upright"),
                  "tilt_deg": Param("number", "largest tilt", 10.0, low=0.0, high=90.0)}

        def evaluate(self, backend):
            z = backend.object_pose(self.spec["object"])[2, 2]
            return bool(z >= math.cos(math.radians(self.spec["tilt_deg"]))), f"z axis {z:.2f}"

    assert validate_success({"predicate": "upright", "object": "cup"}, SCENE, PATH)["tilt_deg"] == 10.0
    with pytest.raises(SpecError, match="lifted"):
        validate_success({"predicate": "lifted", "object": "cup", "height_m": 0.1, "tilt_deg": 3}, SCENE, PATH)
    with pytest.raises(ValueError, match="already registered"):
        register_predicate("lifted")(Upright)


# ------------------------------------------------------------------ dust geometry

def test_sunflower_disc_covers_the_disc_evenly():
    pts = sunflower_disc(64, 0.09)
    r = np.linalg.norm(pts, axis=1)
    assert pts.shape == (64, 2) and r.max() <= 0.09 and r.min() > 0
    gaps = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(64)
    assert gaps.min() > 0.5 * 0.09 * math.sqrt(math.pi / 64)  # no two markers clump
    assert np.array_equal(sunflower_disc(64, 0.09), pts)  # depends only on count and radius
    # Each quadrant holds about a quarter of the markers.
    quadrant = (pts[:, 0] > 0).astype(int) * 2 + (pts[:, 1] > 0)
    assert np.all(np.abs(np.bincount(quadrant, minlength=4) - 16) <= 3)


def test_distance_to_box_matches_the_closest_point():
    T = T_from_xyz_rpy((1.0, 2.0, 0.5), (0.0, 0.0, math.pi / 2))
    half = np.array([0.1, 0.05, 0.02])
    pts = np.array([[1.0, 2.0, 0.5], [1.0, 2.3, 0.5], [1.2, 2.0, 0.5], [1.0, 2.0, 0.6]])
    assert np.allclose(distance_to_box(pts, T, half), [0.0, 0.2, 0.15, 0.08])


def test_pan_floor_and_brush_bristles():
    pan, brush = SCENE.body("frying_pan"), SCENE.body("brush")
    assert floor_height_m(pan) == pytest.approx(pan.params["wall"])
    bristles = bristle_shape(brush)
    assert bristles.kind == "box" and bristles.T_body_shape[2, 3] == pytest.approx(0.0125)


# ------------------------------------------------------------------ evaluation on the backend

def test_lifted_needs_the_rise_and_no_support(backend):
    raw = {"predicate": "lifted", "object": "cup", "height_m": 0.1}
    checker = checker_from_spec(validate_success(raw, SCENE, PATH))
    with backend.state_saver():
        checker.reset(backend)
        assert not checker.success() and "rose 0.000 m" in checker.reason()
        board = _surface_pose(backend, "shelf/board2")
        backend.set_object_pose("cup", board)
        _settle(backend)
        checker.update(backend)
        assert not checker.success() and "rests on shelf" in checker.reason()
        T = SCENE.body("cup").T_world_body.copy()
        T[2, 3] += 0.5
        backend.set_object_pose("cup", T)
        _settle(backend, 1)
        checker.update(backend)  # high enough and nothing under it, but falling, not held
        assert not checker.success() and "no gripper holds it" in checker.reason()


def test_inside_the_sink_basin(backend):
    checker = checker_from_spec(validate_success(
        {"predicate": "inside", "object": "teacup", "container": "sink/basin", "depth_m": 0.22}, SCENE, PATH))
    with backend.state_saver():
        checker.reset(backend)
        assert not checker.success() and "outside" in checker.reason()
        T = _surface_pose(backend, "sink/basin") @ T_from_xyz_rpy((0.1, -0.05, 0.01))
        backend.set_object_pose("teacup", T)
        _settle(backend)
        checker.update(backend)
        assert checker.success(), checker.reason()
        T[2, 3] += 0.5
        backend.set_object_pose("teacup", T)
        checker.update(backend)
        assert not checker.success() and "height" in checker.reason()


def test_stacked_plates(backend):
    checker = checker_from_spec(validate_success({"predicate": "stacked", "objects": ["plate_c", "plate_b", "plate_a"]},
                                                 SCENE, PATH))
    with backend.state_saver():
        checker.reset(backend)
        assert not checker.success() and "plate_b" in checker.reason()
        T = backend.object_pose("plate_c")
        for name in ("plate_b", "plate_a"):
            T = T @ T_from_xyz_rpy((0.01, 0.0, 0.032))
            backend.set_object_pose(name, T)
        checker.update(backend)  # in place, but no contact yet: not resting on each other
        assert not checker.success() and "not resting on" in checker.reason()
        _settle(backend)
        checker.update(backend)
        assert checker.success(), checker.reason()
        backend.set_object_pose("plate_a", SCENE.body("plate_a").T_world_body)
        checker.update(backend)
        assert not checker.success() and "plate_a" in checker.reason()


def test_placed_on_needs_upright_resting_released_and_still(backend):
    checker = checker_from_spec(validate_success({"predicate": "placed_on", "object": "cup", "surface": "shelf/board2"},
                                                 SCENE, PATH))
    with backend.state_saver():
        checker.reset(backend)
        assert not checker.success() and "off the" in checker.reason()
        board = _surface_pose(backend, "shelf/board2")
        backend.set_object_pose("cup", board @ T_from_xyz_rpy((0.0, 0.0, 0.002)))
        checker.update(backend)
        assert not checker.success()  # not resting yet, nor still
        _settle(backend, 5)
        checker.update(backend)
        assert not checker.success() and "still for" in checker.reason()
        for _ in range(12):
            _settle(backend, 1)
            checker.update(backend)
        assert checker.success(), checker.reason()
        # The same cup on its side, on the same board: not placed.
        side = board @ T_from_xyz_rpy((0.0, 0.0, 0.05), (math.pi / 2, 0.0, 0.0))
        backend.set_object_pose("cup", side)
        for _ in range(40):
            _settle(backend, 1)
            checker.update(backend)
        assert not checker.success() and "tilted" in checker.reason()


def test_dust_needs_pressing_bristles_moving_along_the_floor():
    dust = Dust(SCENE.body("frying_pan"), SCENE.body("brush"), 16, 0.09)
    T_pan = SCENE.body("frying_pan").T_world_body
    marker = dust.positions_world(T_pan)[0]
    bottom = dust.T_tool_bristles[:3, 3] - [0.0, 0.0, dust.bristle_half_extents[2]]

    def at(dx: float, up_m: float) -> np.ndarray:
        return T_from_xyz_rpy(marker - bottom + [dx, 0.0, up_m])

    dust.update(T_pan, at(0.0, 0.005), [])  # 5 mm above: the simulator reports no contact
    assert dust.update(T_pan, at(0.004, 0.005), []) == 0
    touching = [(marker + [0.004, 0.0, 0.0], 2.0)]  # a bristle contact on the floor, 2 N
    assert dust.update(T_pan, at(0.004, 0.0), [(marker, 0.2)]) == 0  # too light
    assert dust.update(T_pan, at(0.004, 0.0), touching) == 0  # pressing but not moving along the floor
    assert dust.update(T_pan, at(0.008, 0.0), [(marker + [0.0, 0.0, 0.05], 2.0)]) == 0  # a contact off the floor
    assert dust.update(T_pan, at(0.012, 0.0), touching) >= 1  # pressing and moving: the marker is wiped
    assert dust.state.removed[0]


def test_dust_is_removed_by_scrubbing_only(backend):
    """A brush held 5 mm above the pan floor, swept over every marker, removes no dust; the same brush
    pressing on the floor and moving along it removes the markers it passes over."""
    raw = {"predicate": "dust_removed", "object": "frying_pan", "tool": "brush", "count": 16, "radius_m": 0.09,
           "fraction": 0.8}
    checker = checker_from_spec(validate_success(raw, SCENE, PATH))
    with backend.state_saver():
        checker.reset(backend)
        state = checker.dust_state
        assert state is not None and state.count == 16 and state.removed_count == 0
        dust = Dust(SCENE.body("frying_pan"), SCENE.body("brush"), 16, 0.09)
        T_pan = backend.object_pose("frying_pan")
        markers = dust.positions_world(T_pan)
        assert np.allclose(markers[:, 2], T_pan[2, 3] + SCENE.body("frying_pan").params["wall"])
        bottom = dust.T_tool_bristles[:3, 3] - [0.0, 0.0, dust.bristle_half_extents[2]]  # bristles' bottom, brush frame

        def sweep(height_m: float, points: np.ndarray) -> list[int]:
            """Move the brush in 2 mm steps through ``points`` with its bristles ``height_m`` over the floor."""
            wiped = []
            for a, b in zip(points, points[1:]):
                for s in np.linspace(0.0, 1.0, max(2, int(np.linalg.norm(b - a) / 0.002))):
                    p = (1 - s) * a + s * b
                    backend.set_object_pose("brush", T_from_xyz_rpy(p - bottom + [0.0, 0.0, height_m]))
                    _settle(backend, 1)
                    checker.update(backend)
                wiped.append(checker.dust_state.removed_count)
            return wiped

        # A free brush falls 5 mm in one control step, so in this world it hovers 2 cm up; the held brush of
        # a scrub 6 mm above the floor is tests/test_annotation.py's (slow) recording.
        assert sweep(0.02, markers) == [0] * 15
        wiped = sweep(-0.002, markers)  # pressing into the floor (the solver pushes back: a contact force)
        assert wiped[-1] >= 13 and np.all(np.diff(wiped) >= 0), wiped
        assert checker.success(), checker.reason()
    checker.reset(backend)
    assert checker.dust_state.removed_count == 0 and not checker.success()  # a reset brings the dust back
