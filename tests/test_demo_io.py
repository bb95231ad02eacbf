"""Demo files: the robomimic layout, exact round trips, crash safety, recording from the backend."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

from momagen.errors import SpecError
from momagen.io.demos import (
    OBS_KEYS,
    DatasetInfo,
    Demo,
    DemoWriter,
    Frames,
    StepRecorder,
    list_demos,
    load_demo,
    scene_from_data,
    scene_to_dict,
    state_layout,
    subtask_boundaries,
)
from momagen.sim_backends import BackendConfig, make_backend
from momagen.world.geometry import T_from_xyz_rpy
from momagen.world.robot import load_robot
from momagen.world.scene import scene_from_dict

SPEC = load_robot("r1")
SCENE = scene_from_dict({
    "robot": {"base": [0.0, 0.0, 1.5707963], "keyframe": "canonical"},
    "bodies": [{"name": "floor", "kind": "floor", "pose": [0, 0, 0, 0], "params": {"size": [4.0, 4.0]}},
               {"name": "table", "kind": "table", "pose": [0.0, 1.2, 0.0, 0.0]},
               {"name": "cup", "kind": "cup", "pose": [0.1, 1.0, 0.75, 0.3]},
               {"name": "chair", "kind": "chair", "pose": [-1.0, 0.5, 0.0, 0.0], "params": {"height": 0.47}}]})
ANNOTATION = {"phases": [
    {"type": "uncoordinated", "left": None,
     "right": {"object_ref": "cup", "attached_obj": None, "mp_end_step": 3, "subtask_term_step": 6,
               "retract_type": "no_retract", "symmetric_object": False}},
    {"type": "coordinated",
     "left": {"object_ref": "robot", "attached_obj": None, "mp_end_step": 7, "subtask_term_step": 9,
              "retract_type": "no_retract", "symmetric_object": False},
     "right": {"object_ref": "robot", "attached_obj": "cup", "mp_end_step": 6, "subtask_term_step": 8,
               "retract_type": "retract_to_canonical_pose", "symmetric_object": False}}]}
INFO = DatasetInfo(task="lift_cup", robot="r1", backend="pybullet", backend_config=BackendConfig().to_dict(),
                   control_hz=30.0, level="D1", method="momagen", seed=7, source_demo="tasks/x/source_demo.hdf5",
                   config={"attempts": 3}, scene=scene_to_dict(SCENE), annotation=ANNOTATION)


def _frames(rng: np.random.Generator, n: int, objects=("cup", "chair")) -> Frames:
    return Frames(q=rng.normal(size=(n, 23)), qd=rng.normal(size=(n, 23)), base_pose=rng.normal(size=(n, 3)),
                  eef_pose=rng.normal(size=(n, 2, 7)), gripper_width=rng.uniform(size=(n, 2)),
                  held=[(None, "cup" if i % 3 else None) for i in range(n)],
                  object_poses={o: rng.normal(size=(n, 7)) for o in objects}, proprio=rng.normal(size=(n, 21)))


def synthetic_demo(seed: int = 0, steps: int = 10) -> Demo:
    rng = np.random.default_rng(seed)
    return Demo(actions=rng.normal(size=(steps, 21)), obs=_frames(rng, steps), final=_frames(rng, 1),
                scene=scene_to_dict(SCENE), joint_names=SPEC.joint_names, annotation=ANNOTATION, success=True)


def _assert_same(a: Demo, b: Demo) -> None:
    assert np.array_equal(a.actions, b.actions)
    for frames_a, frames_b in ((a.obs, b.obs), (a.final, b.final)):
        for key in ("q", "qd", "base_pose", "eef_pose", "gripper_width", "proprio"):
            assert np.array_equal(getattr(frames_a, key), getattr(frames_b, key)), key
        assert frames_a.held == frames_b.held
        assert frames_a.object_poses.keys() == frames_b.object_poses.keys()
        for name in frames_a.object_poses:
            assert np.array_equal(frames_a.object_poses[name], frames_b.object_poses[name])
    assert a.scene == b.scene and a.annotation == b.annotation and a.success == b.success
    assert a.joint_names == b.joint_names


def test_round_trip_is_exact(tmp_path):
    demo = synthetic_demo()
    with DemoWriter(tmp_path / "d.hdf5", INFO) as writer:
        assert writer.append(demo) == "demo_0"
    back = load_demo(tmp_path / "d.hdf5")
    _assert_same(demo, back)
    assert back.name == "demo_0" and back.num_steps == 10 and back.object_names == ("cup", "chair")
    assert back.attrs["task"] == "lift_cup" and back.attrs["seed"] == 7 and back.attrs["config"] == {"attempts": 3}
    assert back.attrs["backend_config"] == BackendConfig().to_dict()
    assert back.held_at(10) == demo.final.held[0] and back.held_at(1) == (None, "cup")


def test_robomimic_layout(tmp_path):
    demo = synthetic_demo(steps=12)
    with DemoWriter(tmp_path / "d.hdf5", INFO) as writer:
        writer.append(demo)
    with h5py.File(tmp_path / "d.hdf5", "r") as f:
        data, g = f["data"], f["data/demo_0"]
        assert data.attrs["total"] == 12 and g.attrs["num_samples"] == 12
        env_args = json.loads(data.attrs["env_args"])
        assert env_args["env_name"] == "lift_cup" and env_args["env_kwargs"]["backend"] == "pybullet"
        for key in ("task", "robot", "scene", "backend", "backend_config", "control_hz", "level", "method", "seed",
                    "source_demo", "env_args"):
            assert f.attrs[key] == data.attrs[key], key
        assert json.loads(g.attrs["annotation"]) == ANNOTATION == json.loads(data.attrs["annotation"])
        K = 2 * 23 + 2 * 7
        shapes = {"actions": (12, 21), "states": (12, K), "rewards": (12,), "dones": (12,),
                  "obs/joint_pos": (12, 23), "obs/joint_vel": (12, 23), "obs/base_pose": (12, 3),
                  "obs/left_eef_pose": (12, 7), "obs/right_eef_pose": (12, 7), "obs/gripper_width": (12, 2),
                  "obs/proprio": (12, 21), "datagen_info/eef_pose": (12, 2, 7), "datagen_info/base_pose": (12, 3),
                  "datagen_info/gripper_width": (12, 2), "datagen_info/held_objects": (12, 2),
                  "datagen_info/object_poses/cup": (12, 7), "datagen_info/object_poses/chair": (12, 7),
                  "datagen_info/subtask_boundaries": (2, 2, 3), "final/states": (1, K), "final/obs/joint_pos": (1, 23),
                  "final/datagen_info/object_poses/cup": (1, 7)}
        for key, shape in shapes.items():
            assert g[key].shape == shape, key
        assert set(g["obs"]) == set(OBS_KEYS)
        assert g["dones"][-1] == 1 and g["rewards"][-1] == 1 and g["rewards"][:-1].sum() == 0
        # The state layout attribute tells where each quantity is in a state row.
        layout = json.loads(g.attrs["state_layout"])
        assert layout == state_layout(23, ("cup", "chair"))
        states = g["states"][()]
        for entry in layout:
            cols = states[:, entry["start"]:entry["start"] + entry["size"]]
            ref = {"q": demo.obs.q, "qd": demo.obs.qd}.get(entry["key"])
            ref = ref if ref is not None else demo.obs.object_poses[entry["key"].split("/", 1)[1]]
            assert np.array_equal(cols, ref), entry["key"]
        assert g["datagen_info/held_objects"][1, 1] == b"cup" and g["datagen_info/held_objects"][0, 1] == b""
        assert np.array_equal(g["obs/left_eef_pose"][()], demo.obs.eef_pose[:, 0])


def test_subtask_boundaries_start_each_phase_at_the_previous_end():
    b = subtask_boundaries(ANNOTATION)
    assert b.tolist() == [[[-1, -1, -1], [0, 3, 6]], [[6, 7, 9], [6, 6, 8]]]


def test_writer_appends_and_continues_numbering(tmp_path):
    path = tmp_path / "d.hdf5"
    with DemoWriter(path, INFO) as writer:
        writer.append(synthetic_demo(0, 5))
        writer.append(synthetic_demo(1, 7))
    with DemoWriter(path, INFO, mode="a") as writer:
        assert writer.append(synthetic_demo(2, 4)) == "demo_2"
    assert list_demos(path) == ["demo_0", "demo_1", "demo_2"]
    _assert_same(load_demo(path, 1), synthetic_demo(1, 7))
    with h5py.File(path, "r") as f:
        assert f["data"].attrs["total"] == 16


def test_a_killed_writer_keeps_every_completed_demo(tmp_path):
    path = tmp_path / "d.hdf5"
    script = textwrap.dedent(f"""
        import os, sys
        sys.path.insert(0, {str(__file__.rsplit('/', 1)[0])!r})
        import momagen.io.demos as io
        from test_demo_io import INFO, synthetic_demo
        writer = io.DemoWriter({str(path)!r}, INFO)
        writer.append(synthetic_demo(0, 50))
        writer.append(synthetic_demo(1, 50))
        def dying(group, frames):
            group.create_dataset("states", data=frames.states())
            os._exit(3)
        io._write_frames = dying
        writer.append(synthetic_demo(2, 50))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 3, proc.stderr
    assert list_demos(path)[:2] == ["demo_0", "demo_1"]
    _assert_same(load_demo(path, 0), synthetic_demo(0, 50))
    _assert_same(load_demo(path, 1), synthetic_demo(1, 50))


def test_read_errors_name_the_file_and_key(tmp_path):
    with pytest.raises(SpecError, match="does not exist"):
        load_demo(tmp_path / "missing.hdf5")
    (tmp_path / "text.hdf5").write_text("not hdf5")
    with pytest.raises(SpecError, match="not a readable HDF5"):
        load_demo(tmp_path / "text.hdf5")
    with h5py.File(tmp_path / "empty.hdf5", "w") as f:
        f.create_group("stuff")
    with pytest.raises(SpecError) as err:
        load_demo(tmp_path / "empty.hdf5")
    assert err.value.field == "data"
    with DemoWriter(tmp_path / "d.hdf5", INFO) as writer:
        writer.append(synthetic_demo())
    with pytest.raises(SpecError, match="demo_0"):
        load_demo(tmp_path / "d.hdf5", 4)
    with h5py.File(tmp_path / "d.hdf5", "a") as f:
        del f["data/demo_0/datagen_info/object_poses/cup"]
    with pytest.raises(SpecError) as err:
        load_demo(tmp_path / "d.hdf5")
    assert err.value.field == "data/demo_0/datagen_info/object_poses/cup"


def test_scene_description_rebuilds_the_scene_exactly():
    scene = SCENE.replace_body(SCENE.body("cup").with_pose(T_from_xyz_rpy((0.1 / 3, 1.0, 0.75), (0, 0, math.pi / 7))))
    data = json.loads(json.dumps(scene_to_dict(scene)))
    back = scene_from_data(data)
    assert back.names == scene.names and back.robot_base_xyyaw == scene.robot_base_xyyaw
    for a, b in zip(scene.bodies, back.bodies):
        assert np.array_equal(a.T_world_body, b.T_world_body) and a.kind == b.kind and a.params == b.params
        assert [(x.kind, x.size, x.T_body_shape.tolist()) for x in a.shapes] == \
            [(y.kind, y.size, y.T_body_shape.tolist()) for y in b.shapes]
    with pytest.raises(SpecError, match="scene"):
        scene_from_data({"bodies": [{"name": "x"}]})


def test_step_recorder_observes_before_each_action(tmp_path):
    with make_backend("pybullet", SPEC, BackendConfig()) as sim:
        sim.load_scene(SCENE)
        rec = StepRecorder(sim, SPEC, ["cup"])
        q = sim.joint_positions()
        seen = []
        for t in range(12):
            target = q.copy()
            target[SPEC.group_indices("base")] += [0.0, 0.02 * (t + 1), 0.0]  # world +y: the robot's forward
            seen.append(sim.joint_positions())
            rec.record(SPEC.action_from_q(target, (-1.0, 1.0)))
        demo = rec.finish(annotation=None)
        assert np.array_equal(demo.obs.q, np.array(seen))
        assert np.array_equal(demo.final.q[0], sim.joint_positions())
        T_eef = sim.link_pose(SPEC.arms["left"].eef_frame)
        assert np.allclose(demo.final.eef_pose[0, 0, :3], T_eef[:3, 3])
    assert demo.object_names == ("cup",) and demo.num_steps == 12
    v = demo.obs.proprio[6, :3]
    assert v[0] > 0.1 and abs(v[1]) < 0.05 * v[0]  # base velocity in the base frame: forward
    assert np.array_equal(demo.obs.proprio[:, 3:7], demo.obs.q[:, SPEC.group_indices("torso")])
    assert np.array_equal(demo.obs.proprio[:, 19:], demo.obs.gripper_width)
    assert demo.obs.gripper_width[-1, 1] < demo.obs.gripper_width[0, 1]  # the right gripper closes
    with DemoWriter(tmp_path / "r.hdf5", INFO) as writer:
        writer.append(demo)
    back = load_demo(tmp_path / "r.hdf5")
    _assert_same(demo, back)
    with h5py.File(tmp_path / "r.hdf5", "r") as f:
        assert "subtask_boundaries" not in f["data/demo_0/datagen_info"]  # no annotation, no boundaries
