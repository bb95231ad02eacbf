"""A new task written as YAML only, its scripted source demo, lint and open-loop replay, and the CLIs."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import imageio.v2 as imageio
import numpy as np
import pytest

from momagen import lint, replay
from momagen.authoring.lint import lint_task
from momagen.authoring.scripted import Grippers, T_world_side_grasp, actions_for, hold, solve_or_raise
from momagen.io.demos import (
    DatasetInfo,
    Demo,
    DemoWriter,
    Frames,
    StepRecorder,
    annotation_from_phases,
    load_demo,
    scene_to_dict,
)
from momagen.io.replay import replay_demo
from momagen.planning.kinematics import Kinematics
from momagen.planning.motion import joint_ramp
from momagen.sim_backends import BackendConfig, make_backend
from momagen.taskspec.predicates import make_checker
from momagen.taskspec.task import load_task

SCENE_YAML = """
robot: {base: [0.0, 0.0, 0.0], keyframe: canonical}
bodies:
  - {name: floor, kind: floor, pose: [0.0, 0.0, 0.0, 0.0], params: {size: [4.0, 4.0]}}
  - {name: table, kind: table, pose: [1.05, 0.0, 0.0, 0.0], params: {size: [0.8, 1.2], height: 0.75}}
"""

TASK_YAML = """
name: lift_cup_test
description: Lift the cup off a small table, next to a box.
robot: r1
scene: scene.yaml
robot_start: {{base: [0.1, 0.0, 0.0], keyframe: canonical}}
objects:
  - {{name: cup, kind: cup, surface: table/top, at: [-0.25, 0.2], yaw_deg: 0}}
  - {{name: crate, kind: box, surface: table/top, at: [-0.1, -0.3], params: {{size: [0.15, 0.1, 0.08], mass: 0.5}}}}
success: {{predicate: lifted, object: cup, height_m: 0.08}}
randomization:
  D0: {{objects: {{cup: {{shift_m: 0.05, yaw_deg: 10}}}}}}
  D1: {{objects: {{cup: {{surface: table/top, yaw_deg: 180}}}}}}
  D2: {{extends: D1}}
source_demo: source_demo.hdf5
annotation:
  phases:
{phases}
"""

GOOD_PHASES = """
    - type: uncoordinated
      left: {{object_ref: cup, attached_obj: null, mp_end_step: {pregrasp}, subtask_term_step: {closed}}}
      right: null
    - type: uncoordinated
      left: {{object_ref: table, attached_obj: cup, mp_end_step: {carry}, subtask_term_step: {lifted}}}
      right: null
"""

BROKEN_PHASES = """
    - type: uncoordinated
      left: {object_ref: cup, attached_obj: cup, mp_end_step: 100, subtask_term_step: 90}
      right: {object_ref: table, attached_obj: null, mp_end_step: 5, subtask_term_step: 5}
    - type: coordinated
      left: {object_ref: cup, attached_obj: null, mp_end_step: 50, subtask_term_step: 9999}
      right: null
"""


def write_task(folder: Path, phases: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scene.yaml").write_text(SCENE_YAML)
    (folder / "task.yaml").write_text(TASK_YAML.format(phases=phases))


def record_source_demo(folder: Path) -> dict[str, int]:
    """Script drive, untuck, pregrasp, approach, close, lift and hold in the task's scene (assisted
    grasps); write the demo and the annotation steps. Returns the step at the end of each segment."""
    write_task(folder, GOOD_PHASES.format(pregrasp=1, closed=2, carry=3, lifted=4))
    task = load_task(folder)
    spec, rng = task.robot, np.random.default_rng(0)
    kin = Kinematics(spec)
    config = BackendConfig(grasp_mode="assisted")
    with make_backend("pybullet", spec, config) as sim:
        sim.load_scene(task.scene)
        dt = sim.control_dt
        center = sim.object_pose("cup")[:3, 3] + [0.0, 0.0, 0.45 * task.scene.body("cup").params["height"]]
        grasp, pregrasp = T_world_side_grasp(center, 0.0), T_world_side_grasp(center, 0.0, standoff_m=0.12)
        q = sim.joint_positions()
        base, torso = spec.group_indices("base"), spec.group_indices("torso")
        q_stand = spec.keyframe_q("untucked")
        q_stand[base] = [center[0] - 0.55, center[1] - 0.2, 0.0]
        q_pre = solve_or_raise(kin, "left", pregrasp, q_stand, rng, with_torso=True)
        q_grasp = solve_or_raise(kin, "left", grasp, q_pre, rng)
        lift = grasp.copy()
        lift[2, 3] += 0.12
        q_lift = solve_or_raise(kin, "left", lift, q_grasp, rng)
        q_drive = q.copy()
        q_drive[base] = q_stand[base]
        q_untuck = q_stand.copy()
        q_untuck[torso] = q[torso]
        opened, closed = Grippers(), Grippers(left=1.0)
        segments = [("drive", actions_for(spec, joint_ramp(spec, q, q_drive, dt), opened)),
                    ("untuck", actions_for(spec, joint_ramp(spec, q_drive, q_untuck, dt), opened)),
                    ("pregrasp", actions_for(spec, joint_ramp(spec, q_untuck, q_pre, dt), opened)),
                    ("approach", actions_for(spec, joint_ramp(spec, q_pre, q_grasp, dt, speed=0.25), opened)),
                    ("closed", hold(spec, q_grasp, closed, 20)),
                    ("lifted", actions_for(spec, joint_ramp(spec, q_grasp, q_lift, dt, speed=0.25), closed)),
                    ("hold", hold(spec, q_lift, closed, 10))]
        recorder, checker = StepRecorder(sim, spec, task.objects), make_checker(task)
        checker.reset(sim)
        ends = {}
        for name, actions in segments:
            for action in actions:
                recorder.record(action)
                checker.update(sim)
            ends[name] = len(recorder)
        ends["carry"] = ends["closed"] + 5
        write_task(folder, GOOD_PHASES.format(**ends))
        task = load_task(folder)
        demo = recorder.finish(annotation_from_phases(task.phases), checker.success())
    info = DatasetInfo(task=task.name, robot=spec.name, backend="pybullet", backend_config=config.to_dict(),
                       control_hz=config.control_hz, task_path=str(task.path), method="scripted",
                       scene=scene_to_dict(task.scene), annotation=demo.annotation)
    with DemoWriter(task.source_demo, info) as writer:
        writer.append(demo)
    return ends


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> tuple[Path, dict[str, int]]:
    folder = tmp_path_factory.mktemp("tasks") / "lift_cup_test"
    ends = record_source_demo(folder)
    return folder, ends


def _variant(source_folder: Path, dest: Path, phases: str | None = None) -> Path:
    dest.mkdir(parents=True)
    for name in ("scene.yaml", "task.yaml", "source_demo.hdf5"):
        shutil.copy(source_folder / name, dest / name)
    if phases is not None:
        (dest / "task.yaml").write_text(TASK_YAML.format(phases=phases))
    return dest


def test_lint_accepts_the_new_task(source, capsys):
    folder, ends = source
    report = lint_task(folder)
    assert report.ok, "\n".join(map(str, report.problems))
    assert report.task == "lift_cup_test" and report.phases == 2 and report.steps == ends["hold"]
    assert report.replay is not None and report.replay.success
    assert lint.main([str(folder)]) == 0
    assert capsys.readouterr().out.strip() == f"OK: lift_cup_test (2 phases, {ends['hold']} steps, replay success)"


def test_replay_is_deterministic(source):
    folder, ends = source
    demo, task = load_demo(folder / "source_demo.hdf5"), load_task(folder)
    first, second = replay_demo(demo, task), replay_demo(demo, task)
    for result in (first, second):
        assert result.success, result.reason
        assert ends["closed"] < result.first_success_step <= ends["lifted"]
        assert result.max_deviation_m < 1e-6  # the replay retraces the recording
    assert np.array_equal(first.final_q, second.final_q)
    assert first.final_object_poses.keys() == {"cup", "crate"}
    for name, pose in first.final_object_poses.items():
        assert np.array_equal(pose, second.final_object_poses[name])
    assert first.final_object_poses["cup"][2] > 0.75 + 0.08


def test_a_broken_annotation_gives_every_problem_at_once(source, tmp_path, capsys):
    folder = _variant(source[0], tmp_path / "lift_cup_test", BROKEN_PHASES)
    report = lint_task(folder)
    fields = [p.field for p in report.problems]
    expected = {"annotation.phases[0].left.mp_end_step",  # after its subtask_term_step
                "annotation.phases[0].left.attached_obj",  # the cup is not in the left hand before the grasp
                "annotation.phases[0].right.mp_end_step",  # equal steps for an arm that moves
                "annotation.phases[1].type",  # a coordinated phase with one arm
                "annotation.phases[1].left.mp_end_step",  # before the end of phase 0
                "annotation.phases[1].left.subtask_term_step"}  # beyond the demo
    assert expected <= set(fields), fields
    assert lint.main([str(folder)]) == 1
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == len(report.problems) >= len(expected)
    assert all(line.startswith(f"{folder / 'task.yaml'}: annotation.phases[") for line in lines)
    assert any("9999 is beyond the source demo" in line for line in lines)


def test_lint_catches_a_demo_that_does_not_match(source, tmp_path):
    folder = _variant(source[0], tmp_path / "drift" / "lift_cup_test")
    with h5py.File(folder / "source_demo.hdf5", "a") as f:
        f["data/demo_0/datagen_info/object_poses/cup"][40:, 0] += 0.05  # the recording says the cup moved
    problems = lint_task(folder).problems
    assert [p.field for p in problems] == ["source_demo"] and "drifts" in problems[0].message
    other = _variant(source[0], tmp_path / "other" / "lift_cup_test")
    with h5py.File(other / "source_demo.hdf5", "a") as f:
        f["data"].attrs["task"] = "pick_cup"
    problems = lint_task(other).problems
    assert len(problems) == 1 and "recorded for task 'pick_cup'" in problems[0].message
    with h5py.File(other / "source_demo.hdf5", "a") as f:
        del f["data/demo_0/datagen_info/object_poses/crate"]
    problems = lint_task(other).problems
    assert len(problems) == 1 and "datagen_info/object_poses/crate" in problems[0].message
    (other / "source_demo.hdf5").unlink()
    problems = lint_task(other).problems
    assert [p.field for p in problems] == ["source_demo"] and "does not exist" in problems[0].message


def test_a_malformed_task_is_one_problem(source, tmp_path, capsys):
    folder = _variant(source[0], tmp_path / "lift_cup_test")
    text = (folder / "task.yaml").read_text().replace("predicate: lifted", "predicate: levitated")
    (folder / "task.yaml").write_text(text)
    report = lint_task(folder)
    assert len(report.problems) == 1 and report.problems[0].field == "success.predicate"
    assert "lifted" in report.problems[0].message  # lists the valid predicates
    assert lint.main([str(folder)]) == 1
    assert capsys.readouterr().out.startswith(f"{folder / 'task.yaml'}: success.predicate: unknown predicate")


def test_replay_cli_prints_the_verdict_and_writes_the_video(source, tmp_path, capsys):
    folder, ends = source
    video = tmp_path / "replay.mp4"
    assert replay.main([str(folder / "source_demo.hdf5"), "--video", str(video), "--frame-every", "15"]) == 0
    verdict, summary = capsys.readouterr().out.strip().splitlines()
    assert verdict.startswith("SUCCESS: lift_cup_test") and "cup rose" in verdict
    summary = json.loads(summary)
    assert summary["success"] and summary["steps"] == ends["hold"]
    assert set(summary["final_object_poses"]) == {"cup", "crate"}
    frames = [frame for frame in imageio.get_reader(video)]  # list() trips on the reader's infinite length hint
    assert len(frames) == ends["hold"] // 15 and frames[0].shape == (256, 3 * 256 + 384, 3)  # eyes, both wrists, third person


def test_replay_of_an_unfinished_demo_fails(source, tmp_path, capsys):
    folder, ends = source
    demo = load_demo(folder / "source_demo.hdf5")
    cut = ends["closed"]
    short = Demo(actions=demo.actions[:cut], obs=_rows(demo.obs, 0, cut), final=_rows(demo.obs, cut, cut + 1),
                 scene=demo.scene, joint_names=demo.joint_names, annotation=None, success=False)
    info = DatasetInfo(task=demo.attrs["task"], robot="r1", backend="pybullet",
                       backend_config=demo.attrs["backend_config"], control_hz=30.0, task_path=demo.attrs["task_path"])
    with DemoWriter(tmp_path / "short.hdf5", info) as writer:
        writer.append(short)
    assert replay.main([str(tmp_path / "short.hdf5")]) == 1
    verdict = capsys.readouterr().out.splitlines()[0]
    assert verdict.startswith("FAILURE: lift_cup_test") and "rose 0.0" in verdict


def _rows(frames: Frames, start: int, stop: int) -> Frames:
    return Frames(q=frames.q[start:stop], qd=frames.qd[start:stop], base_pose=frames.base_pose[start:stop],
                  eef_pose=frames.eef_pose[start:stop], gripper_width=frames.gripper_width[start:stop],
                  held=frames.held[start:stop], object_poses={n: p[start:stop] for n, p in frames.object_poses.items()},
                  proprio=frames.proprio[start:stop])


@pytest.mark.parametrize("module, args, words", [
    ("momagen.lint", ["tasks/no_such_task_folder"], ["no_such_task_folder", "valid tasks are", "pick_cup"]),
    ("momagen.lint", ["/nonexistent/folder/task.yaml"], ["task file does not exist"]),
    ("momagen.replay", ["/nonexistent/demo.hdf5"], ["demo file does not exist"]),
])
def test_cli_user_errors_are_one_paragraph(module, args, words):
    proc = subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=120,
                          cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 2, proc.stderr
    err = "\n".join(line for line in proc.stderr.splitlines() if not line.startswith("pybullet build time"))
    assert err.startswith("error: ") and "Traceback" not in err and "\n\n" not in err
    for w in words:
        assert w in err.replace("\n", " ")


def test_replay_cli_reports_a_file_that_is_not_hdf5(tmp_path):
    bad = tmp_path / "notes.hdf5"
    bad.write_text("these are not demos")
    proc = subprocess.run([sys.executable, "-m", "momagen.replay", str(bad)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "not a readable HDF5 file" in proc.stderr.replace("\n", " ")
