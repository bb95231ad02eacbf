"""The robot spec: loading, validation against the URDF, and the errors a user sees."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from momagen.errors import SpecError, UnknownNameError
from momagen.planning.collision import check_keyframes
from momagen.world.robot import GROUPS, available_robots, load_robot

R1_DIR = Path(__file__).resolve().parents[1] / "momagen" / "robots" / "r1"


@pytest.fixture(scope="module")
def spec():
    return load_robot("r1")


def write_spec(tmp_path: Path, edit) -> Path:
    """Copy the R1 spec + URDF into tmp_path, apply ``edit`` to the parsed YAML, write it back."""
    shutil.copy(R1_DIR / "r1.urdf", tmp_path / "r1.urdf")
    data = yaml.safe_load((R1_DIR / "robot.yaml").read_text())
    edit(data)
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_r1_is_registered_and_complete(spec):
    assert "r1" in available_robots()
    assert spec.action_dim == 21
    assert [g for g, _ in spec.action_layout] == ["base", "torso", "left_arm", "left_gripper", "right_arm", "right_gripper"]
    assert [len(spec.joint_groups[g]) for g in GROUPS] == [3, 4, 6, 2, 6, 2]
    assert len(spec.joint_names) == 23
    assert set(spec.cameras) >= {"eyes", "left_wrist", "right_wrist"}
    assert spec.head_camera == "eyes"
    assert spec.arm_workspace_heading_rad == pytest.approx((-math.pi / 4, math.pi / 4))
    # Every joint has position and velocity limits from the URDF.
    lo, hi = spec.limits()
    assert np.all(lo < hi) and np.all(spec.velocity_limits() > 0)


def test_action_layout_round_trip(spec):
    q = spec.keyframe_q("untucked", (1.0, -2.0, 0.5))
    a = spec.action_from_q(q, gripper_cmd=(1.0, -1.0))
    sl = spec.action_slices()
    assert a.shape == (21,)
    np.testing.assert_allclose(a[sl["base"]], [1.0, -2.0, 0.5])
    np.testing.assert_allclose(a[sl["left_arm"]], spec.keyframes["untucked"]["left_arm"])
    assert a[sl["left_gripper"]][0] == 1.0 and a[sl["right_gripper"]][0] == -1.0


def test_camera_intrinsics(spec):
    cam = spec.cameras["eyes"]
    K = cam.intrinsics(128, 128)
    # A point on the top image edge is at half the vertical field of view.
    assert math.degrees(2 * math.atan(64 / K[1, 1])) == pytest.approx(cam.fov_y_deg)


def test_unknown_robot_lists_valid():
    with pytest.raises(UnknownNameError, match="r1"):
        load_robot("r2d2")


def test_wrong_urdf_path_names_file_and_field(tmp_path):
    path = write_spec(tmp_path, lambda d: d.update(urdf="missing.urdf"))
    with pytest.raises(SpecError) as err:
        load_robot(path)
    assert err.value.file == str(path) and err.value.field == "urdf"
    assert "missing.urdf" in str(err.value)


@pytest.mark.parametrize("edit, field, words", [
    (lambda d: d["joint_groups"]["torso"].append("no_such_joint"), "joint_groups.torso", "no_such_joint"),
    (lambda d: d["arms"]["left"].update(eef_frame="hand"), "arms.left.eef_frame", "hand"),
    (lambda d: d["keyframes"]["canonical"].update(torso=[9.0, 0.0, 0.0, 0.0]), "keyframes.canonical.torso", "limits"),
    (lambda d: d["keyframes"]["canonical"].update(torso=[0.0, 0.0]), "keyframes.canonical.torso", "4 numbers"),
    (lambda d: d["cameras"]["eyes"].update(width="wide"), "cameras.eyes.width", "int"),
    (lambda d: d.pop("head_camera"), "head_camera", "missing"),
    (lambda d: d["action_layout"].pop(), "action_layout", "exactly once"),
    (lambda d: d.update(colour="red"), "colour", "unknown field"),
    # what "Adding a robot" promises
    (lambda d: d["joint_groups"]["base"].reverse(), "joint_groups.base", "prismatic along x"),
    (lambda d: d["joint_groups"]["base"].pop(), "joint_groups.base", "three joints"),
    (lambda d: d["joint_groups"]["torso"].append(d["joint_groups"]["left_arm"][0]), "joint_groups.left_arm",
     "already in joint_groups.torso"),
    (lambda d: d["gripper"].update(open=0.3), "gripper.open", "outside the limits"),
    (lambda d: d.update(head_link="left_arm_link1"), "head_link", "fixed to it"),
])
def test_malformed_spec_names_the_field(tmp_path, edit, field, words):
    path = write_spec(tmp_path, edit)
    with pytest.raises(SpecError) as err:
        load_robot(path)
    assert err.value.field == field
    assert str(path) in str(err.value) and words in str(err.value)


def test_a_self_colliding_keyframe_is_an_error_naming_it(tmp_path):
    """Checked when a task loads its robot (the check needs the planning world)."""
    check_keyframes(load_robot(write_spec(tmp_path, lambda d: None)))
    path = write_spec(tmp_path, lambda d: d["keyframes"]["untucked"].update(left_arm=[0.22, -0.67, -2.59, -2.9, 1.03, 1.36]))
    with pytest.raises(SpecError) as err:
        check_keyframes(load_robot(path))
    assert err.value.field == "keyframes.untucked" and str(path) in str(err.value)
    assert "left_arm_link3 with torso_link4" in str(err.value)


def test_broken_yaml_and_urdf(tmp_path):
    bad = tmp_path / "robot.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(SpecError, match="not valid YAML"):
        load_robot(bad)
    path = write_spec(tmp_path, lambda d: None)
    (tmp_path / "r1.urdf").write_text("<robot><link name='a'>")
    with pytest.raises(SpecError, match="cannot read the URDF"):
        load_robot(path)


def test_mesh_collision_geometry_is_an_error_naming_the_link(tmp_path):
    path = write_spec(tmp_path, lambda d: None)
    urdf = (tmp_path / "r1.urdf").read_text()
    box = urdf.index("<collision")
    urdf = urdf[:box] + '<collision><geometry><mesh filename="hand.stl"/></geometry></collision>' + urdf[box:]
    (tmp_path / "r1.urdf").write_text(urdf)
    with pytest.raises(SpecError) as err:
        load_robot(path)
    assert "mesh collision geometry is not supported" in str(err.value) and err.value.field.startswith("link ")
    assert str(tmp_path / "r1.urdf") in str(err.value)
