"""Soft visibility of the base path in a whole attempt (issue 4): in pick_cup's room a 35 cm box on
the dining table, between the robot's start and the cup, hides the cup from the shortest drive.
With the hidden cost (``route_hidden_weight``) the attempt drives a route in sight of the cup and
the cup is in view in more of the drive's frames; without it the planned path is kept."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from momagen.io.demos import load_demo
from momagen.planning.kinematics import Kinematics
from momagen.sim_backends import make_backend
from momagen.tamp import source, visibility
from momagen.tamp.config import GenerationConfig
from momagen.tamp.generator import Attempt
from momagen.tamp.methods import get_method
from momagen.taskspec.task import load_task
from momagen.world.assets import build_body
from momagen.world.geometry import make_T

BOX_XY = (1.6, -1.3)  # on the table, 0.4 m from the cup towards the start at the origin


@pytest.fixture(scope="module")
def runs():
    task = load_task("pick_cup")
    box = build_body("box_on_table", "box", make_T((*BOX_XY, 0.75)), {"size": [0.4, 0.3, 0.35], "mass": 0.0})
    scene = replace(task.scene, bodies=task.scene.bodies + (box,))
    demo = load_demo(task.source_demo)
    phases = source.segment_source(demo, task)
    kin = Kinematics(task.robot)
    out = {}
    with make_backend("pybullet", task.robot, task.backend_config(**GenerationConfig().backend_overrides())) as backend:
        for weight in (3.0, 0.0):
            config = replace(GenerationConfig(), route_hidden_weight=weight)
            attempt = Attempt(task, demo, phases, scene, backend, kin, get_method("momagen"), config,
                              np.random.default_rng(0))
            result = attempt.run()
            assert result.success, f"{result.failure}: {result.reason}"
            routes = [d for _, d in attempt.tree.graph.nodes(data=True) if d["kind"] == "base_route"]
            q = np.concatenate([result.demo.obs.q, result.demo.final.q])
            start, end, target = result.nav_steps[0]
            backend.load_scene(scene)
            backend.save_state()
            seen, _ = visibility.navigation_visibility_raycast(backend, task.robot, q[start:end], target,
                                                               np.random.default_rng(0), every=5)
            out[weight] = (routes, seen)
    return out


def test_the_costed_route_replaces_the_shadowed_path(runs):
    (route,), _ = runs[3.0]
    assert route["outcome"] == "ok"
    v = route["values"]
    assert v["hidden_m"] > 1.0, "the shortest path runs in the box's shadow"
    assert v["route_hidden_m"] < v["hidden_m"] - 0.4 and v["route_length_m"] < v["length_m"] + 1.0


def test_the_cup_is_in_view_longer_and_without_the_cost_the_path_is_kept(runs):
    (plain,), seen_plain = runs[0.0]
    assert plain["outcome"] == "kept"
    _, seen_route = runs[3.0]
    assert seen_route > seen_plain + 0.15, (seen_route, seen_plain)
