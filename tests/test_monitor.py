"""The execution monitor: an arm swept through a bottle on a table fails the attempt as
``disturbed_scene``; an arm swept into a table top fails it as ``execution_collision``, unless the
phase touches that table on purpose."""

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
from momagen.tamp.monitor import COLLISION_N, DISTURB_M, ExecutionFailed
from momagen.taskspec.task import load_task
from momagen.world.assets import build_body
from momagen.world.geometry import T_from_xyz_rpy


def _attempt(bodies):
    """An attempt of pick_cup in its room with ``bodies(hand, q_untucked)`` added, started."""
    task = load_task("pick_cup")
    spec, kin = task.robot, Kinematics(task.robot)
    base = task.scene.robot_base_xyyaw
    q_untucked = spec.keyframe_q("untucked", base)
    hand = kin.fk(q_untucked, spec.arms["left"].palm_link)[:3, 3]  # the palm, not between the open fingers
    scene = replace(task.scene, bodies=task.scene.bodies + bodies(hand))
    demo = load_demo(task.source_demo)
    with make_backend("pybullet", spec, task.backend_config(**GenerationConfig().backend_overrides())) as backend:
        attempt = Attempt(task, demo, source.segment_source(demo, task), scene, backend, kin, get_method("momagen"),
                          GenerationConfig(), np.random.default_rng(0))
        attempt.start()
        yield attempt, q_untucked


def _untuck(cmd, q_untucked):
    ramp = joint_ramp(cmd.spec, cmd.q_cmd, q_untucked, cmd.backend.control_dt, speed=0.5)
    return np.concatenate([ramp, np.repeat(q_untucked[None], 30, axis=0)])  # and hold while the arm catches up


@pytest.fixture(scope="module")
def setup():
    """pick_cup's room with a side table and a bottle where the left hand goes when the arms untuck."""
    def bodies(hand):
        top = float(hand[2] - 0.2)  # below the hand's whole way out
        return (build_body("side_table", "table", T_from_xyz_rpy((hand[0], hand[1], 0.0)),
                           {"size": [0.16, 0.16], "height": top}),
                build_body("bottle_0", "bottle", T_from_xyz_rpy((hand[0], hand[1], top + 0.0015)), {"height": 0.35}))
    yield from _attempt(bodies)


@pytest.fixture(scope="module")
def table_in_the_way():
    """pick_cup's room with a (static) table whose top the left hand sweeps through when the arms untuck."""
    def bodies(hand):
        return (build_body("side_table", "table", T_from_xyz_rpy((hand[0], hand[1], 0.0)),
                           {"size": [0.16, 0.16], "height": float(hand[2] + 0.02)}),)
    yield from _attempt(bodies)


def test_the_monitor_watches_what_the_task_does_not_move(setup):
    attempt, _ = setup
    assert attempt.cmd.monitor.names == ["bottle_0"]  # not the cup (a task object), not the furniture


def test_an_arm_swept_through_a_bottle_fails_as_disturbed_scene(setup):
    attempt, q_untucked = setup
    cmd = attempt.cmd
    snap = cmd.snapshot()
    ramp = _untuck(cmd, q_untucked)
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


def test_an_arm_pressed_into_a_table_fails_as_execution_collision(table_in_the_way):
    attempt, q_untucked = table_in_the_way
    cmd = attempt.cmd
    snap = cmd.snapshot()
    with pytest.raises(ExecutionFailed) as err:
        cmd.send_q(_untuck(cmd, q_untucked))
    exc = err.value
    (link, body), = exc.pairs
    assert exc.kind == "execution_collision" and body == "side_table" and link.startswith("left_")
    force, step = (float(exc.reason.split(" pressed ")[1].split(" N")[0]),
                   int(exc.reason.rsplit("at step ", 1)[1]))
    assert force > COLLISION_N and 0 < step <= len(cmd.steps)
    # On the search tree, the failing node names the link pair (the rerun view boxes it).
    cmd.restore(snap)
    attempt.execute = lambda i, plan: cmd.send_q(_untuck(cmd, q_untucked)) or True  # type: ignore[method-assign]
    assert not attempt.monitored_execute(0, PhasePlan(None, cmd.q_cmd, None, 0))
    assert attempt.tree.failure.kind == "execution_collision"
    node = next(d for _, d in attempt.tree.graph.nodes(data=True) if d["kind"] == "monitor")
    assert node["pairs"] == ((link, "side_table"),) and "side_table" in node["reason"]
    cmd.restore(snap)


def test_a_body_the_phase_touches_on_purpose_may_be_pressed(table_in_the_way):
    attempt, q_untucked = table_in_the_way
    cmd = attempt.cmd
    snap = cmd.snapshot()
    cmd.monitor.allowed = {"side_table"}
    try:
        cmd.send_q(_untuck(cmd, q_untucked))  # the same sweep, no failure
        assert any(c.body_b == "side_table" and c.normal_force > COLLISION_N
                   for c in cmd.backend.contacts(cmd.spec.name))
    finally:
        cmd.monitor.allowed = set()
        cmd.restore(snap)
