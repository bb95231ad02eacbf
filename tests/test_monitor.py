"""The execution monitor: an arm swept through a bottle on a table fails the attempt as ``disturbed_scene``."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from momagen.io.demos import load_demo
from momagen.planning.kinematics import Kinematics
from momagen.planning.motion import joint_ramp
from momagen.sim_backends import make_backend
from momagen.tamp import source
from momagen.tamp.config import GenerationConfig
from momagen.tamp.generator import Attempt, PhasePlan
from momagen.tamp.methods import get_method
from momagen.tamp.monitor import DISTURB_M, ExecutionFailed
from momagen.taskspec.task import load_task
from momagen.world.assets import build_body
from momagen.world.geometry import T_from_xyz_rpy


@pytest.fixture(scope="module")
def setup():
    """pick_cup's room with a side table and a bottle where the left hand goes when the arms untuck."""
    task = load_task("pick_cup")
    spec, kin = task.robot, Kinematics(task.robot)
    base = task.scene.robot_base_xyyaw
    q_untucked = spec.keyframe_q("untucked", base)
    hand = kin.fk(q_untucked, spec.arms["left"].palm_link)[:3, 3]  # the palm, not between the open fingers
    top = float(hand[2] - 0.2)  # below the hand's whole way out
    table = build_body("side_table", "table", T_from_xyz_rpy((hand[0], hand[1], 0.0)), {"size": [0.16, 0.16], "height": top})
    bottle = build_body("bottle_0", "bottle", T_from_xyz_rpy((hand[0], hand[1], top + 0.0015)), {"height": 0.35})
    scene = replace(task.scene, bodies=task.scene.bodies + (table, bottle))
    demo = load_demo(task.source_demo)
    with make_backend("pybullet", spec, task.backend_config(**GenerationConfig().backend_overrides())) as backend:
        attempt = Attempt(task, demo, source.segment_source(demo, task), scene, backend, kin, get_method("momagen"),
                          GenerationConfig(), np.random.default_rng(0))
        attempt.start()
        yield attempt, q_untucked


def test_the_monitor_watches_what_the_task_does_not_move(setup):
    attempt, _ = setup
    assert attempt.cmd.monitor.names == ["bottle_0"]  # not the cup (a task object), not the furniture


def test_an_arm_swept_through_a_bottle_fails_as_disturbed_scene(setup):
    attempt, q_untucked = setup
    cmd = attempt.cmd
    snap = cmd.snapshot()
    ramp = joint_ramp(cmd.spec, cmd.q_cmd, q_untucked, cmd.backend.control_dt, speed=0.5)
    ramp = np.concatenate([ramp, np.repeat(q_untucked[None], 30, axis=0)])  # and hold while the arm catches up
    with pytest.raises(ExecutionFailed) as err:
        cmd.send_q(ramp)
    assert err.value.kind == "disturbed_scene" and err.value.bodies == ("bottle_0",)
    assert f"> {DISTURB_M} m" in err.value.reason
    # Through the search, the same execution is a failed plan of class disturbed_scene, then backed out of.
    cmd.restore(snap)
    attempt.execute = lambda i, plan: cmd.send_q(ramp) or True  # type: ignore[method-assign]
    assert not attempt.monitored_execute(0, PhasePlan(None, cmd.q_cmd, None, 0))
    assert attempt.tree.failure.kind == "disturbed_scene"
    monitors = [d for _, d in attempt.tree.graph.nodes(data=True) if d["kind"] == "monitor"]
    assert [d["outcome"] for d in monitors] == ["fail"] and "bottle_0" in monitors[0]["reason"]
    cmd.restore(snap)
    assert np.linalg.norm(cmd.backend.object_pose("bottle_0")[:3, 3] - cmd.monitor.rest["bottle_0"]) < 1e-6


def test_a_motion_that_misses_the_bottle_passes(setup):
    attempt, _ = setup
    cmd = attempt.cmd
    snap = cmd.snapshot()
    q = cmd.q_cmd.copy()
    q[cmd.torso_idx[-1]] += 0.3  # turn the torso a little, arms tucked
    cmd.send_q(joint_ramp(cmd.spec, cmd.q_cmd, q, cmd.backend.control_dt))
    cmd.restore(snap)
