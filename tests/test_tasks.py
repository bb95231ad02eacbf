"""The shipped tasks: each source demo lints clean and replays to success, twice identically."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from momagen.authoring.lint import lint_task
from momagen.errors import SpecError
from momagen.io.demos import load_demo
from momagen.io.replay import replay_demo
from momagen.taskspec.task import available_tasks, load_task

TASKS = [t for t in available_tasks() if load_task(t).source_demo.is_file()]


def test_all_four_tasks_are_shipped():
    assert set(available_tasks()) >= {"pick_cup", "tidy_table", "put_dishes_away", "clean_frying_pan"}


@pytest.mark.parametrize("name", TASKS)
def test_source_demo_lints_clean_and_replays_identically(name):
    report = lint_task(name)
    assert report.ok, "\n".join(str(p) for p in report.problems)
    task = load_task(name)
    demo = load_demo(task.source_demo)
    first, second = replay_demo(demo, task), replay_demo(demo, task)
    assert first.success and second.success, first.reason
    # A place is judged once the hand has let go: at the first successful step no gripper holds what
    # was placed (a plate still in the gripper is not stacked, a teacup still held is not inside).
    placed = {"stacked": task.success.get("objects", [None])[1:], "inside": [task.success.get("object")]}
    for obj in placed.get(task.success["predicate"], []):
        assert obj not in demo.held_at(min(first.first_success_step, demo.num_steps)), (obj, first.first_success_step)
    np.testing.assert_array_equal(first.final_q, second.final_q)
    for obj in first.final_object_poses:
        np.testing.assert_array_equal(first.final_object_poses[obj], second.final_object_poses[obj])


def test_an_unknown_object_ref_lists_task_objects_and_furniture(tmp_path):
    folder = tmp_path / "pick_cup"
    shutil.copytree(Path(__file__).resolve().parents[1] / "tasks" / "pick_cup", folder)
    text = (folder / "task.yaml").read_text()
    (folder / "task.yaml").write_text(text.replace("object_ref: cup", "object_ref: cupboard", 1))
    with pytest.raises(SpecError) as err:
        load_task(folder)
    assert err.value.field == "annotation.phases[0].left.object_ref"
    assert "a task object or furniture" in str(err.value) and "dining_table" in str(err.value)
