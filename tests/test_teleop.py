"""Keyboard teleop without a display: what each key does to the commanded action."""

from __future__ import annotations

import numpy as np
import pytest

from momagen.authoring.teleop import KEY_DOWN, KEY_ENTER, KEY_SPACE, KEY_TRIGGERED, KeyboardTeleop
from momagen.planning.kinematics import Kinematics
from momagen.world.geometry import rotation_angle
from momagen.world.robot import load_robot

DT = 1 / 30


@pytest.fixture()
def teleop():
    spec = load_robot("r1")
    return KeyboardTeleop(Kinematics(spec), spec.keyframe_q("untucked", (1.0, 2.0, np.pi / 2)), DT)


def hold(teleop, *keys, steps=1):
    for _ in range(steps):
        action = teleop.step({ord(k) if isinstance(k, str) else k: KEY_DOWN for k in keys})
    return action


def press(teleop, key):
    return teleop.step({ord(key) if isinstance(key, str) else key: KEY_TRIGGERED | KEY_DOWN})


def test_base_keys_move_in_the_robot_frame(teleop):
    sl = teleop.spec.action_slices()["base"]
    a = hold(teleop, "w", steps=30)  # 1 s forward while facing +y
    np.testing.assert_allclose(a[sl], [1.0, 2.0 + teleop.rates.base_mps, np.pi / 2], atol=1e-9)
    a = hold(teleop, "d", steps=30)  # strafe right while facing +y = world +x
    np.testing.assert_allclose(a[sl][:2], [1.0 + teleop.rates.base_mps, 2.0 + teleop.rates.base_mps], atol=1e-9)
    a = hold(teleop, "q", steps=15)
    assert a[sl][2] == pytest.approx(np.pi / 2 + 0.5 * teleop.rates.base_radps)


def test_hand_keys_move_the_selected_eef(teleop):
    spec, kin = teleop.spec, teleop.kin
    left0 = kin.fk(teleop.state.q, spec.arms["left"].eef_frame)
    right0 = kin.fk(teleop.state.q, spec.arms["right"].eef_frame)
    hold(teleop, "u", steps=15)  # +z for 0.5 s
    left1 = kin.fk(teleop.state.q, spec.arms["left"].eef_frame)
    assert left1[2, 3] - left0[2, 3] == pytest.approx(0.5 * teleop.rates.hand_mps, abs=2e-3)
    assert rotation_angle(left0[:3, :3].T @ left1[:3, :3]) < np.radians(1.5)
    press(teleop, "2")
    hold(teleop, "i", steps=10)  # robot +x is world +y here
    right1 = kin.fk(teleop.state.q, spec.arms["right"].eef_frame)
    assert right1[1, 3] - right0[1, 3] == pytest.approx(10 * DT * teleop.rates.hand_mps, abs=2e-3)
    np.testing.assert_allclose(kin.fk(teleop.state.q, spec.arms["left"].eef_frame), left1, atol=1e-9)


def test_gripper_toggle_and_recording_events(teleop):
    sl = teleop.spec.action_slices()
    a = press(teleop, KEY_SPACE)
    assert a[sl["left_gripper"]][0] == 1.0 and a[sl["right_gripper"]][0] == -1.0
    a = press(teleop, KEY_SPACE)
    assert a[sl["left_gripper"]][0] == -1.0
    press(teleop, KEY_ENTER)
    assert teleop.state.recording and teleop.state.events == ["start"]
    hold(teleop, "w")
    assert teleop.state.events == []
    press(teleop, KEY_ENTER)
    assert not teleop.state.recording and teleop.state.events == ["save"]


def test_torso_crouch_stays_within_limits(teleop):
    spec = teleop.spec
    lo, hi = spec.limits(spec.joint_groups["torso"])
    eyes0 = teleop.kin.fk(teleop.state.q, spec.cameras["eyes"].frame)[2, 3]
    hold(teleop, "t", steps=300)
    q = teleop.state.q[spec.group_indices("torso")]
    assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)
    assert teleop.kin.fk(teleop.state.q, spec.cameras["eyes"].frame)[2, 3] < eyes0 - 0.1


def test_unreachable_hand_jog_reports_and_keeps_target(teleop):
    failed_q = None
    for _ in range(200):  # 0.8 m forward: beyond the arm's reach
        q = teleop.state.q.copy()
        hold(teleop, "i")
        if "ik_failed:left" in teleop.state.events:
            failed_q = q
            break
    assert failed_q is not None, "jogging beyond reach never reported an IK failure"
    np.testing.assert_array_equal(teleop.state.q, failed_q)  # the target stays where it last was reachable
