"""Recording a source demo never destroys data: only the annotation's step fields change, and only on success."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from momagen.authoring.annotation import with_recorded_steps
from momagen.errors import SpecError
from momagen.taskspec.task import load_task

REPO = Path(__file__).resolve().parents[1]
FLOW = """name: t  # a comment that stays
annotation:
  phases:
    - type: uncoordinated
      left: {object_ref: cup, attached_obj: null, mp_end_step: 10, subtask_term_step: 20, retract_type: no_retract}
      right: null
sim: {physics_hz: 120}   # after the annotation: it must survive
"""
BLOCK_WITHOUT_STEPS = """annotation:
  phases:
    - type: uncoordinated
      left:
        object_ref: cup
        retract_type: no_retract
      right: {object_ref: cup}
# trailing comment
"""


def test_only_the_step_values_change():
    out = with_recorded_steps(FLOW, [{"left": (111, 222)}])
    assert out == FLOW.replace("mp_end_step: 10", "mp_end_step: 111").replace("subtask_term_step: 20", "subtask_term_step: 222")


def test_absent_steps_are_inserted_in_flow_and_block_mappings():
    out = with_recorded_steps(BLOCK_WITHOUT_STEPS, [{"left": (5, 9), "right": (6, 8)}])
    phase = yaml.safe_load(out)["annotation"]["phases"][0]
    assert (phase["left"]["mp_end_step"], phase["left"]["subtask_term_step"]) == (5, 9)
    assert phase["left"]["retract_type"] == "no_retract"
    assert phase["right"] == {"object_ref": "cup", "mp_end_step": 6, "subtask_term_step": 8}
    assert out.endswith("# trailing comment\n")


def test_a_recording_that_does_not_match_the_annotation_is_refused():
    with pytest.raises(SpecError, match="marked 2 phases"):
        with_recorded_steps(FLOW, [{"left": (1, 2)}, {"left": (3, 4)}])
    with pytest.raises(SpecError, match="annotates no subtask"):
        with_recorded_steps(FLOW, [{"right": (1, 2)}])


@pytest.fixture()
def task_copy(tmp_path):
    """pick_cup in a folder of its own, with a sim block after the annotation."""
    folder = tmp_path / "pick_cup"
    shutil.copytree(REPO / "tasks" / "pick_cup", folder)
    (folder / "task.yaml").write_text((folder / "task.yaml").read_text() + "sim: {physics_hz: 120}\n")
    return folder


def record(folder: Path, script: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "tools" / "record_source_demo.py"), "--task", str(folder),
                           "--script", str(script)], capture_output=True, text=True, timeout=600)


def test_a_failed_recording_leaves_the_demo_and_task_file_intact(task_copy, tmp_path):
    script = tmp_path / "idle.py"  # marks the phase but never lifts the cup
    script.write_text("def record(op, task):\n    op.pause(0.5)\n    return [{'left': (5, op.steps)}]\n")
    demo_before = (task_copy / "source_demo.hdf5").read_bytes()
    yaml_before = (task_copy / "task.yaml").read_text()
    proc = record(task_copy, script)
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert (task_copy / "source_demo.hdf5").read_bytes() == demo_before
    assert (task_copy / "task.yaml").read_text() == yaml_before
    assert (task_copy / "source_demo.failed.hdf5").is_file()  # kept for inspection


def test_a_good_recording_writes_the_steps_and_keeps_the_rest(task_copy):
    text = (task_copy / "task.yaml").read_text()
    ann = yaml.safe_load(text)["annotation"]
    arm = ann["phases"][0]["left"]
    bare = {k: v for k, v in arm.items() if k not in ("mp_end_step", "subtask_term_step")}
    (task_copy / "task.yaml").write_text(text.replace(yaml.safe_dump(arm, default_flow_style=True, sort_keys=False,
                                                                     width=1000).strip(),
                                                      yaml.safe_dump(bare, default_flow_style=True, sort_keys=False,
                                                                     width=1000).strip()))
    assert "mp_end_step" not in (task_copy / "task.yaml").read_text()  # annotated before its first recording
    load_task(task_copy)  # loads without steps
    proc = record(task_copy, REPO / "tools" / "source_demos" / "pick_cup.py")
    assert proc.returncode == 0, proc.stderr[-2000:]
    task = load_task(task_copy)
    assert task.phases[0].recorded and task.sim == {"physics_hz": 120}
    assert (task_copy / "task.yaml").read_text().endswith("sim: {physics_hz: 120}\n")
    assert not (task_copy / "source_demo.recording.hdf5").exists()


@pytest.mark.slow
def test_a_brush_held_6_mm_over_the_pan_wipes_no_dust(tmp_path):
    """The shipped scrub with its bristles held 6 mm above the floor instead of pressing on it (the
    earlier recording's height): nothing touches the pan, no dust is removed, and the recording fails
    without touching the shipped files."""
    folder = tmp_path / "clean_frying_pan"
    shutil.copytree(REPO / "tasks" / "clean_frying_pan", folder)
    script = tmp_path / "hover.py"
    text = (REPO / "tools" / "source_demos" / "clean_frying_pan.py").read_text()
    assert "HOVER_M = -60.0, 12.0, -0.003" in text
    script.write_text(text.replace("HOVER_M = -60.0, 12.0, -0.003", "HOVER_M = -60.0, 12.0, 0.006"))
    proc = record(folder, script)
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert '"reason": "0/16 dust markers removed' in proc.stdout
