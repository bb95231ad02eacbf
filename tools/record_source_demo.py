"""Record a task's source demo with the scripted operator (no human teleoperator is available here).

    python tools/record_source_demo.py --task pick_cup [--seed 0] [--grasp-mode physical|assisted] [--script FILE]
    python tools/record_source_demo.py --all

The demos shipped in ``tasks/<name>/source_demo.hdf5`` were made with this tool, not by a person:
:class:`momagen.authoring.operator.Operator` drives in legs with hesitations, weaves, overshoots and
corrects, pauses before contact, and moves at varying speeds. Each task's script lives in
``tools/source_demos/<task>.py`` as ``record(op, task) -> list of phase step marks``.

The tool records into a temporary file next to the demo. Only when the task's success predicate
holds at the end does it replace ``source_demo.hdf5`` with it and write the recorded step indices
into ``task.yaml``'s annotation (only the ``mp_end_step`` / ``subtask_term_step`` fields, inserted
where absent: :mod:`momagen.authoring.annotation`; comments and a ``sim:`` block stay), so the
annotation and the demo always agree. A failed recording changes neither: it is kept as
``source_demo.failed.hdf5`` for inspection and the tool exits 1. Users with a display record their
own demos with ``tools/teleop.py`` into the same format and annotate them by hand.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
from pathlib import Path

import numpy as np

from momagen.authoring.annotation import with_recorded_steps
from momagen.authoring.operator import Operator
from momagen.cli import run
from momagen.errors import MomagenError
from momagen.io.demos import DatasetInfo, DemoWriter, StepRecorder, annotation_from_phases, scene_to_dict
from momagen.planning.collision import CollisionWorld
from momagen.planning.kinematics import Kinematics
from momagen.sim_backends import make_backend
from momagen.tamp.config import GenerationConfig
from momagen.taskspec.predicates import make_checker
from momagen.taskspec.task import ArmSubtask, Phase, TaskSpec, available_tasks, load_task

SCRIPTS = Path(__file__).resolve().parent / "source_demos"
REPO = Path(__file__).resolve().parents[1]


def load_script(task: str, path: Path | None = None):
    path = path or SCRIPTS / f"{task}.py"
    if not path.is_file():
        known = sorted(p.stem for p in SCRIPTS.glob("*.py"))
        raise MomagenError(f"no operator script for task '{task}' in {SCRIPTS} (scripts: {', '.join(known)})")
    spec = importlib.util.spec_from_file_location(f"source_demo_{task}", path)
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def phases_with_steps(task: TaskSpec, marks: list[dict[str, tuple[int, int]]]) -> tuple[Phase, ...]:
    """The task's annotation with the recorded (mp_end_step, subtask_term_step) of each arm."""
    if len(marks) != len(task.phases):
        raise MomagenError(f"the {task.name} script marked {len(marks)} phases, the task has {len(task.phases)}")
    out = []
    for phase, mark in zip(task.phases, marks):
        arms: dict[str, ArmSubtask | None] = {}
        for side, a in phase.arms.items():
            if a is None:
                arms[side] = None
                continue
            mp_end, term = mark[side]
            arms[side] = ArmSubtask(a.object_ref, a.attached_obj, int(mp_end), int(term), a.retract_type,
                                    a.symmetric_object)
        out.append(Phase(phase.type, arms))
    return tuple(out)


def record(task_name: str, seed: int, grasp_mode: str = "", script_path: Path | None = None) -> dict:
    task = load_task(task_name)
    script = load_script(task.name, script_path)
    config = task.backend_config(**GenerationConfig(grasp_mode=grasp_mode).backend_overrides())  # the generator's physics
    rng = np.random.default_rng(seed)
    with make_backend("pybullet", task.robot, config) as backend:
        backend.load_scene(task.scene)
        checker = make_checker(task)
        checker.reset(backend)
        recorder = StepRecorder(backend, task.robot)
        world = CollisionWorld(task.robot, task.scene)
        op = Operator(backend, Kinematics(task.robot), rng, recorder.record, collision_world=world,
                      on_step=lambda: checker.update(backend))
        marks = script.record(op, task)
        success = checker.success()
        phases = phases_with_steps(task, marks)
        annotation = annotation_from_phases(phases)
        demo = recorder.finish(annotation=annotation, success=success)
        info = DatasetInfo(task=task.name, robot=task.robot.name, backend="pybullet", backend_config=config.to_dict(),
                           control_hz=config.control_hz, task_path=os.path.relpath(task.path, REPO),
                           method="scripted_operator", seed=seed, scene=scene_to_dict(task.scene)).for_backend(backend)
        recording = task.source_demo.with_name(task.source_demo.stem + ".recording.hdf5")
        with DemoWriter(recording, info) as writer:
            writer.append(demo)
    if success:  # only a good recording replaces the demo and its annotation steps
        task_yaml = with_recorded_steps(task.path.read_text(), marks, task.path)
        os.replace(recording, task.source_demo)
        task.path.write_text(task_yaml)
        written = task.source_demo
    else:
        written = task.source_demo.with_name(task.source_demo.stem + ".failed.hdf5")
        os.replace(recording, written)
    base = demo.obs.base_pose
    moving = np.linalg.norm(np.diff(base[:, :2], axis=0), axis=1) / op.dt > 0.02
    summary = {"task": task.name, "success": success, "reason": checker.reason(), "steps": demo.num_steps,
               "duration_s": round(demo.num_steps * op.dt, 1), "base_motion_fraction": round(float(moving.mean()), 3),
               "base_travel_m": round(float(np.linalg.norm(np.diff(base[:, :2], axis=0), axis=1).sum()), 2),
               "file": str(written), "annotation": annotation}
    return summary


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", help=f"one of {', '.join(available_tasks())}")
    parser.add_argument("--all", action="store_true", help="record every task that has a script")
    parser.add_argument("--seed", type=int, default=0, help="seed of the operator's hesitations and noise")
    parser.add_argument("--grasp-mode", default="", choices=["physical", "assisted"],
                        help="default: the task's (sim: grasp_mode in task.yaml; physical unless it says otherwise)")
    parser.add_argument("--script", type=Path, default=None,
                        help="operator script (default tools/source_demos/<task>.py); see README, 'Operator scripts'")
    args = parser.parse_args()
    names = sorted(p.stem for p in SCRIPTS.glob("*.py")) if args.all else [args.task]
    if names == [None]:
        parser.error("give --task NAME or --all")
    failed = 0
    for name in names:
        summary = record(name, args.seed, args.grasp_mode, args.script)
        print(json.dumps({k: v for k, v in summary.items() if k != "annotation"}))
        failed += not summary["success"]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    run(main)
