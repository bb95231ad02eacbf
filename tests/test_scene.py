"""Scene files and the object library: what loads, what each kind builds, what errors say."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from momagen.errors import SpecError, UnknownNameError
from momagen.world.assets import KINDS, build_body
from momagen.world.scene import load_scene, scene_from_dict

DEMO_ROOM = Path(__file__).resolve().parents[1] / "momagen" / "scenes" / "demo_room.yaml"


def shape_bounds(body) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds of a body's shapes in its own frame (conservative for rotated boxes)."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for s in body.shapes:
        half = np.array(s.size) / 2 if s.kind == "box" else (
            np.array([s.size[0], s.size[0], s.size[1] / 2]) if s.kind == "cylinder" else np.full(3, s.size[0]))
        ext = np.abs(s.T_body_shape[:3, :3]) @ half
        lo, hi = np.minimum(lo, s.T_body_shape[:3, 3] - ext), np.maximum(hi, s.T_body_shape[:3, 3] + ext)
    return lo, hi


def test_demo_room_loads():
    scene = load_scene(DEMO_ROOM)
    assert {"table", "cup", "sink", "shelf", "counter"} <= set(scene.names)
    assert scene.body("cup").mass > 0 and scene.body("table").is_static
    with pytest.raises(UnknownNameError, match="cup"):
        scene.body("mug")


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_every_kind_stands_on_its_origin(kind):
    body = build_body("x", kind, np.eye(4))
    lo, hi = shape_bounds(body)
    assert body.shapes and all(s.kind in ("box", "cylinder", "sphere") for s in body.shapes)
    # Origin at the bottom centre: nothing below z=0 except the floor's own slab.
    assert lo[2] >= -0.021 if kind == "floor" else lo[2] == pytest.approx(0.0, abs=1e-9)
    assert hi[2] > 0 or kind == "floor"
    assert abs(lo[0] + hi[0]) < 0.5 * (hi[0] - lo[0]) + 0.2  # roughly centred


def test_cup_is_hollow_and_sink_has_a_basin():
    cup = build_body("cup", "cup", np.eye(4))
    radius = cup.params["radius"]
    # No shape covers the cup's axis above its bottom: a point inside the cup is free.
    inside = np.array([0.0, 0.0, cup.params["height"] / 2])
    for s in cup.shapes:
        local = np.linalg.inv(s.T_body_shape) @ np.append(inside, 1.0)
        if s.kind == "box":
            assert np.any(np.abs(local[:3]) > np.array(s.size) / 2)
        elif s.kind == "cylinder":
            assert abs(local[2]) > s.size[1] / 2 or np.hypot(*local[:2]) > s.size[0]
    assert radius < 0.05
    sink = build_body("sink", "sink", np.eye(4))
    top = sink.params["height"]
    floor_z = top - sink.params["basin"][2]
    assert min(s.T_body_shape[2, 3] + s.size[2] / 2 for s in sink.shapes if s.kind == "box" and
               abs(s.T_body_shape[0, 3]) < 0.01 and abs(s.T_body_shape[1, 3]) < 0.01 and s.size[2] < 0.05) \
        == pytest.approx(floor_z)


@pytest.mark.parametrize("data, field, words", [
    ({"bodies": [{"name": "t", "kind": "tabel", "pose": [0, 0, 0, 0]}]}, "bodies[0].kind", "table"),
    ({"bodies": [{"name": "t", "kind": "table", "pose": [0, 0]}]}, "bodies[0].pose", "[x, y, z, yaw]"),
    ({"bodies": [{"name": "t", "kind": "table", "pose": [0, 0, 0, 0], "params": {"legs": 3}}]},
     "bodies[0].params.legs", "height"),
    ({"bodies": [{"name": "t", "kind": "table", "pose": [0, 0, 0, 0], "params": {"height": "tall"}}]},
     "bodies[0].params.height", "0.75"),
    ({"bodies": [{"name": "t", "kind": "table", "pose": [0, 0, 0, 0]}, {"name": "t", "kind": "cup", "pose": [0, 0, 0, 0]}]},
     "bodies[1].name", "unique"),
    ({"bodies": [{"kind": "cup", "pose": [0, 0, 0, 0]}]}, "bodies[0].name", "required"),
    ({"bodies": []}, "bodies", "non-empty"),
    ({"bodies": [{"name": "c", "kind": "cup", "pose": [0, 0, 0, 0]}], "robot": {"base": [0, 0]}}, "robot.base", "[x, y, yaw]"),
])
def test_bad_scene_names_the_field(data, field, words):
    with pytest.raises(SpecError) as err:
        scene_from_dict(data, "room.yaml")
    assert err.value.field == field and "room.yaml" in str(err.value) and words in str(err.value)


def test_missing_scene_file(tmp_path):
    with pytest.raises(SpecError, match="does not exist"):
        load_scene(tmp_path / "nope.yaml")
