"""Resting bodies sleep in the PyBullet backend (``momagen/sim_backends/pybullet_sleep.py``) without
changing what the robot can do to them or what a restore puts back."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from momagen.sim_backends import BackendConfig, make_backend
from momagen.sim_backends.base import RECORDED_BEFORE
from momagen.world.assets import build_body
from momagen.world.geometry import T_from_xyz_rpy
from momagen.world.robot import load_robot
from momagen.world.scene import load_scene

SCENE_PATH = Path(__file__).resolve().parents[1] / "momagen" / "scenes" / "demo_room.yaml"
MOVERS = ["cup", "plate", "chair", "plant"]  # the dynamic bodies of demo_room
BASE_TOP_M = 0.28  # top of the R1 base box (robots/r1/r1.urdf)


@pytest.fixture(scope="module")
def spec():
    return load_robot("r1")


@pytest.fixture(scope="module")
def scene():
    """demo_room with the robot at the origin facing +x (the table and its cup in front) and a small
    parcel standing on the back of the robot's base."""
    room = replace(load_scene(SCENE_PATH), robot_base_xyyaw=(0.0, 0.0, 0.0), robot_keyframe="canonical")
    parcel = build_body("parcel", "box", T_from_xyz_rpy((-0.2, 0.0, BASE_TOP_M)),
                        {"size": [0.08, 0.08, 0.08], "mass": 0.5})
    return replace(room, bodies=room.bodies + (parcel,))


def hold(sim, q, steps):
    for _ in range(steps):
        sim.step(sim.robot.action_from_q(q))


def asleep(sim) -> list[str]:
    """Bodies Bullet has frozen: a sleeping body's velocity is exactly zero."""
    out = []
    for name in sim.scene.names:
        body = sim.scene.body(name)
        if not body.is_static:
            lin, ang = p.getBaseVelocity(sim.body_uid(name), physicsClientId=sim.client)
            if not any(lin) and not any(ang):
                out.append(name)
    return out


def test_resting_bodies_sleep_but_not_what_the_robot_carries(spec, scene):
    with make_backend("pybullet", spec) as sim:
        sim.load_scene(scene)
        q = sim.joint_positions()
        hold(sim, q, 15)  # 0.5 s: objects still settling from their placement
        hold(sim, q, 60)
        assert asleep(sim) == MOVERS  # the parcel touches the robot: it stays awake
        assert sorted(sim.body_uid(n) for n in MOVERS) == sim._sleepers.sleeping
        # Pull the base from under it: the parcel, kept awake, drops to the floor instead of
        # floating where it stood (which it would do, had it been sent to sleep).
        q_away = q.copy()
        q_away[spec.group_indices("base")[0]] = 0.5
        sim.set_robot_q(q_away)
        hold(sim, q_away, 40)
        assert sim.object_pose("parcel")[2, 3] < 0.05
        assert asleep(sim) == MOVERS + ["parcel"]  # and on the floor it sleeps too


def test_sleeping_bodies_wake_when_moved_or_hit(spec, scene):
    with make_backend("pybullet", spec) as sim:
        sim.load_scene(scene)
        q = sim.joint_positions()
        hold(sim, q, 60)
        assert "cup" in asleep(sim) and "plate" in asleep(sim)
        # Moved by hand into the air: the cup falls back onto the table.
        T = sim.object_pose("cup")
        sim.set_object_pose("cup", T_from_xyz_rpy(T[:3, 3] + [0.0, 0.0, 0.03]))
        hold(sim, q, 30)
        assert sim.object_pose("cup")[2, 3] == pytest.approx(T[2, 3], abs=2e-3)
        # Dropped onto the sleeping plate: the plate is woken and pushed.
        T_plate = sim.object_pose("plate")
        sim.set_object_pose("cup", T_from_xyz_rpy(T_plate[:3, 3] + [0.06, 0.0, 0.1]))
        sim.step(spec.action_from_q(q))
        assert "plate" in asleep(sim)
        hold(sim, q, 10)
        assert "plate" not in asleep(sim)
        assert not np.array_equal(sim.object_pose("plate"), T_plate)


def test_restore_repeats_the_run_whatever_slept_in_between(spec, scene):
    """Save while everything is awake and restore when bodies sleep, and the other way round: the
    restore brings back what slept at the save and the run repeats bit for bit (Bullet's sleep
    timers cannot be set: the restore re-runs the calls since the load); a save changes nothing,
    sleep included."""
    with make_backend("pybullet", spec) as sim:
        sim.load_scene(scene)
        q = sim.joint_positions()
        T = sim.object_pose("cup")
        # Falls, then rests. (From 0.1 m it keeps rocking at 0.01 rad/s on the table's four contact
        # points and never sleeps.)
        sim.set_object_pose("cup", T_from_xyz_rpy(T[:3, 3] + [0.0, 0.0, 0.05]))

        def run(steps):
            out = []
            for _ in range(steps):
                sim.step(spec.action_from_q(q))
                out.append(np.concatenate([sim.joint_positions(), *(sim.object_pose(n).ravel() for n in MOVERS)]))
            return np.array(out)

        awake = sim.save_state()
        first = run(60)
        assert "cup" in asleep(sim)
        sim.restore_state(awake)
        assert sim._sleepers.sleeping == []
        assert np.array_equal(first, run(60))

        assert asleep(sim) == MOVERS  # (the parcel on the base is touched by the robot)
        sleeping = sim.save_state()
        assert asleep(sim) == MOVERS  # a save wakes nothing
        sim.set_object_pose("plate", T_from_xyz_rpy(sim.object_pose("plate")[:3, 3] + [0.0, 0.0, 0.05]))
        second = run(40)
        sim.restore_state(sleeping)
        assert asleep(sim) == MOVERS  # asleep again, where they slept
        assert all(np.array_equal(sim.object_pose(n), T) for n, T in sleeping.object_poses.items())
        sim.set_object_pose("plate", T_from_xyz_rpy(sim.object_pose("plate")[:3, 3] + [0.0, 0.0, 0.05]))
        assert np.array_equal(second, run(40)) and sim.pass_repeats


def test_sleeping_can_be_switched_off_and_old_recordings_replay_without_it(spec, scene):
    with make_backend("pybullet", spec, BackendConfig(sleep_after_s=0.0)) as sim:
        sim.load_scene(scene)
        hold(sim, sim.joint_positions(), 60)
        assert asleep(sim) == [] and sim._sleepers.sleeping == []
    old = {k: v for k, v in BackendConfig().to_dict().items() if k not in RECORDED_BEFORE}
    assert BackendConfig.from_recorded(old).sleep_after_s == 0.0
    assert BackendConfig.from_recorded(BackendConfig().to_dict()) == BackendConfig()
