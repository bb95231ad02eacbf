"""Every registered method runs end to end on pick_cup D0, and does what its strategies say."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from momagen.io.demos import list_demos, load_demo
from momagen.tamp.contact import straight_line
from momagen.tamp.methods import METHODS, Method, register_method
from momagen.taskspec.task import load_task

REPLAYING = [m for m in METHODS.values() if m.base == "replay"]


def run_method(method: str, out, attempts: int) -> dict:
    proc = subprocess.run([sys.executable, "-m", "momagen.search", "--task", "pick_cup", "--level", "D0", "--method", method,
                           "--num-demos", str(attempts), "--max-attempts", str(attempts), "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads((out / "stats.json").read_text())


@pytest.mark.parametrize("name", list(METHODS))
def test_each_method_runs_end_to_end(name, tmp_path):
    method = METHODS[name]
    stats = run_method(name, tmp_path / name, 2 if method.base == "sample" else 3)
    assert stats["method"] == name and stats["attempts"] == len(stats["attempt_log"])
    assert stats["successes"] + sum(stats["failures"].values()) == stats["attempts"]
    for entry in stats["attempt_log"]:  # every failure is explained
        assert entry["success"] or (entry["failure"] in stats["failures"] and entry["reason"])
    if stats["successes"]:
        assert len(list_demos(tmp_path / name / "dataset.hdf5")) == stats["successes"]
    if method.base == "sample":  # pick_cup D0 is easy for the full search and its ablations
        assert stats["successes"] >= 1


def test_replayed_base_follows_the_source(tmp_path):
    """A base-replay baseline stands where the source stood at its pregrasp, whatever the scene."""
    method = REPLAYING[0].name
    stats = run_method(method, tmp_path / "run", 3)
    assert stats["successes"] >= 1, stats["attempt_log"]
    src = load_demo(load_task("pick_cup").source_demo)
    src_pre = src.annotation["phases"][0]["left"]["mp_end_step"]
    demo = load_demo(tmp_path / "run" / "dataset.hdf5", 0)
    pre = demo.annotation["phases"][0]["left"]["mp_end_step"]
    np.testing.assert_allclose(demo.obs.base_pose[pre, :2], src.obs.base_pose[src_pre, :2], atol=0.03)


def test_straight_line_steps():
    T0, T1 = np.eye(4), np.eye(4)
    T1[:3, 3] = [0.1, 0.0, 0.02]
    c, s = np.cos(0.5), np.sin(0.5)
    T1[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    line = straight_line(T0, T1, 0.005, 0.02)
    np.testing.assert_allclose(line[0], T0, atol=1e-12)
    np.testing.assert_allclose(line[-1], T1, atol=1e-9)
    steps = np.linalg.norm(np.diff(line[:, :3, 3], axis=0), axis=1)
    assert steps.max() <= 0.005 + 1e-9 and len(line) == 26  # 0.5 rad at 0.02 rad per step (the 10.2 cm take 21)
    assert np.allclose(line[:, :3, 3] @ [0.02, 0.0, -0.1], 0.0, atol=1e-12)  # on the segment's line


def test_planning_needs_the_constraints_it_relies_on():
    with pytest.raises(ValueError, match="kinematic_feasibility"):
        register_method(Method("broken", "plans without collision checks", ("task_success",), base="replay", approach="plan"))
    assert "broken" not in METHODS


def test_goals_keep_the_commanded_heading_turns():
    """A goal heading 2 pi away from the commanded one is the same heading: no spin in place."""
    from momagen.io.demos import load_demo as load
    from momagen.planning.kinematics import Kinematics
    from momagen.sim_backends import make_backend
    from momagen.tamp import source
    from momagen.tamp.config import GenerationConfig
    from momagen.tamp.generator import Attempt

    task = load_task("pick_cup")
    demo = load(task.source_demo)
    with make_backend("pybullet", task.robot) as sim:
        attempt = Attempt(task, demo, source.segment_source(demo, task), task.scene, sim, Kinematics(task.robot),
                          METHODS["momagen"], GenerationConfig(), np.random.default_rng(0))
        yaw = task.robot.group_indices("base")[2]
        cmd = attempt.cmd
        cmd.q_cmd = task.robot.keyframe_q("canonical")
        cmd.q_cmd[yaw] = 3.2  # continuous heading after a drive across +-pi
        goal = cmd.q_cmd.copy()
        goal[yaw] = -3.05
        assert cmd.same_heading_turns(goal)[yaw] == pytest.approx(-3.05 + 2 * np.pi)
        goal[yaw] = 3.0
        assert cmd.same_heading_turns(goal)[yaw] == pytest.approx(3.0)
