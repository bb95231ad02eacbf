"""``python -m momagen.lint tasks/<name> [--backend pybullet] [--no-replay]``: check a task's files.

Loads the task (a malformed file is one problem: the loader stops at the first error), then collects
every problem it can find rather than the first:

* annotation: each phase's steps are at or after the previous phase's end; ``mp_end_step`` comes
  before ``subtask_term_step`` (equal only for an arm that just holds its ``object_ref``); steps
  lie within the demo (0..T, T being the state after the last action); an active arm has an
  ``object_ref``; a coordinated phase moves both arms in one frame; an attached object is movable;
* source demo: it exists and has the layout of :mod:`momagen.io.demos`, belongs to this task and
  robot and has the task's objects (the annotation is read from ``task.yaml``, so it can be edited
  without rewriting the demo; the copy stored in the file is informative);
* grasps: an ``attached_obj`` is really in that gripper at every step from the phase start to the
  pregrasp (``mp_end_step``; the contact segment may release it, as a place does), and an arm whose
  ``attached_obj`` is null starts the phase with an empty gripper;
* replay: the source demo replays open loop to success, without drifting from the recording.

Each problem is printed as ``<task.yaml>: <field>: <message>``; the exit code is 0 only when there
are none (then it prints ``OK: <task> (N phases, T steps, replay success)``), 1 otherwise, 2 when the
task does not exist.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

from momagen.errors import MomagenError, SpecError, UnknownNameError
from momagen.io.demos import Demo, load_demo
from momagen.io.replay import ReplayResult, replay_demo
from momagen.taskspec.task import REPO_TASKS_DIR, ROBOT_FRAME, TaskSpec, available_tasks, load_task
from momagen.world.robot import SIDES

DRIFT_TOLERANCE_M = 0.01
"""Largest distance (m) between a replayed and a recorded object position that lint accepts."""


@dataclass(frozen=True)
class Problem:
    file: str
    field: str | None
    message: str

    def __str__(self) -> str:
        return f"{self.file}: {self.field}: {self.message}" if self.field else f"{self.file}: {self.message}"


@dataclass
class LintReport:
    """Every problem found in one task, plus what was checked."""

    task: str
    problems: list[Problem] = field(default_factory=list)
    phases: int = 0
    steps: int | None = None
    replay: ReplayResult | None = None

    @property
    def ok(self) -> bool:
        return not self.problems


def resolve_task_file(ref: str | Path, tasks_dir: Path = REPO_TASKS_DIR) -> Path:
    """``tasks/<name>``, a ``task.yaml`` or a task name -> the existing ``task.yaml``; else a user error."""
    path = Path(ref)
    if path.is_dir():
        path = path / "task.yaml"
    elif path.suffix not in (".yaml", ".yml"):
        if not (tasks_dir / str(ref) / "task.yaml").is_file():
            raise UnknownNameError("task", str(ref), available_tasks(tasks_dir))
        path = tasks_dir / str(ref) / "task.yaml"
    if not path.is_file():
        raise SpecError(path, None, "task file does not exist")
    return path


def _display(path: Path) -> str:
    """``path`` relative to the working directory when it is below it (``tasks/<name>/task.yaml``)."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _problem_from(exc: MomagenError, display: str, task_file: Path) -> Problem:
    if isinstance(exc, SpecError):
        same = Path(exc.file).resolve() == task_file.resolve() if exc.file else False
        return Problem(display if same else exc.file, exc.field, exc.message)
    return Problem(display, None, str(exc))


def check_annotation(task: TaskSpec, num_steps: int | None, display: str) -> list[Problem]:
    """Problems of the annotation alone (and of its steps against a demo of ``num_steps`` actions)."""
    out: list[Problem] = []

    def add(fld: str, message: str) -> None:
        out.append(Problem(display, fld, message))

    prev_end: int | None = None
    for i, phase in enumerate(task.phases):
        fld = f"annotation.phases[{i}]"
        active = phase.active_sides
        if phase.type == "coordinated":
            refs = sorted({str(phase.arms[s].object_ref) for s in active})  # type: ignore[union-attr]
            if len(active) != len(SIDES) or len(refs) != 1:
                add(f"{fld}.type", f"a coordinated phase moves both arms in one frame: both arms need the same "
                                   f"object_ref (got {refs})")
        for side in active:
            arm = phase.arms[side]
            assert arm is not None
            af = f"{fld}.{side}"
            if arm.object_ref is None:
                add(f"{af}.object_ref", f"an active arm needs an object_ref (a scene body or '{ROBOT_FRAME}'); use "
                                        f"{side}: null for an idle arm")
            if arm.attached_obj is not None and task.scene.body(arm.attached_obj).is_static:
                add(f"{af}.attached_obj", f"'{arm.attached_obj}' is a static "
                                          f"{task.scene.body(arm.attached_obj).kind}; it cannot be held")
            mp, term = arm.mp_end_step, arm.subtask_term_step
            if mp is None or term is None:
                add(f"{af}.mp_end_step", "no recorded steps yet: record the source demo (tools/record_source_demo.py "
                                         "writes mp_end_step and subtask_term_step)")
                continue
            holds_ref = arm.attached_obj is not None and arm.attached_obj == arm.object_ref
            if mp > term:
                add(f"{af}.mp_end_step", f"{mp} is after subtask_term_step {term}; the pregrasp comes before the end "
                                         "of the subtask")
            elif mp == term and not holds_ref:
                add(f"{af}.mp_end_step", f"{mp} equals subtask_term_step; a moving arm needs mp_end_step < "
                                         "subtask_term_step (equal only for an arm whose attached_obj is its "
                                         "object_ref)")
            for key, value in (("mp_end_step", mp), ("subtask_term_step", term)):
                if prev_end is not None and value < prev_end:
                    add(f"{af}.{key}", f"{value} is before the end of phase {i - 1} (step {prev_end}); phases "
                                       "follow each other in time")
                if num_steps is not None and value > num_steps:
                    add(f"{af}.{key}", f"{value} is beyond the source demo, which has {num_steps} steps (valid steps "
                                       f"0..{num_steps})")
        if phase.recorded:
            prev_end = max(prev_end or 0, phase.end_step)
    return out


def _ranges(steps: list[int]) -> str:
    parts, start = [], steps[0]
    for a, b in zip(steps, steps[1:] + [None]):
        if b != a + 1:
            parts.append(f"{start}" if start == a else f"{start}-{a}")
            start = b
    return ", ".join(parts[:5]) + (", ..." if len(parts) > 5 else "")


def check_grasps(task: TaskSpec, demo: Demo, display: str) -> list[Problem]:
    """Does each gripper hold what the annotation says, in the recorded held objects?"""
    out: list[Problem] = []
    if not all(phase.recorded for phase in task.phases):
        return out  # check_annotation reports the missing steps
    start = 0
    T = demo.num_steps
    for i, phase in enumerate(task.phases):
        for side in phase.active_sides:
            arm = phase.arms[side]
            assert arm is not None
            j = SIDES.index(side)
            af = f"annotation.phases[{i}].{side}.attached_obj"
            if start > T:
                continue
            if arm.attached_obj is None:
                held = demo.held_at(start)[j]
                if held is not None:
                    out.append(Problem(display, af, f"is null but the {side} gripper holds '{held}' at the start of "
                                                    f"the phase (step {start})"))
                continue
            steps = range(start, min(arm.mp_end_step, T) + 1)
            wrong = [t for t in steps if demo.held_at(t)[j] != arm.attached_obj]
            if wrong:
                seen = sorted({demo.held_at(t)[j] or "nothing" for t in wrong})
                out.append(Problem(display, af, f"'{arm.attached_obj}' is not in the {side} gripper of the source demo "
                                                f"at steps {_ranges(wrong)} of {start}-{steps[-1] if steps else start} "
                                                f"(phase start to mp_end_step); it holds {', '.join(seen)} there"))
        start = max(start, phase.end_step)
    return out


def check_demo(task: TaskSpec, demo: Demo, display: str) -> tuple[list[Problem], bool]:
    """Does the source demo belong to this task and robot? Also whether it can be replayed at all
    (actions and joints of this robot; a demo of another task still replays)."""
    fld = "source_demo"
    robot = task.robot
    structural: list[Problem] = []
    if demo.actions.ndim != 2 or demo.actions.shape[1] != robot.action_dim:
        structural.append(Problem(display, fld, f"actions have shape {demo.actions.shape}; robot {robot.name} takes "
                                                f"{robot.action_dim}-D actions"))
    if tuple(demo.joint_names) != robot.joint_names:
        structural.append(Problem(display, fld, f"its joint names differ from robot {robot.name}'s"))
    out = list(structural)
    recorded_for = demo.attrs.get("task")
    if recorded_for != task.name:
        out.append(Problem(display, fld, f"{task.source_demo.name} was recorded for task '{recorded_for}', not "
                                         f"'{task.name}'"))
    kinds = {b["name"]: b["kind"] for b in demo.scene.get("bodies", [])}
    for name in task.objects:
        kind = task.scene.body(name).kind
        if kinds.get(name) != kind:
            out.append(Problem(display, fld, f"its scene has no {kind} '{name}' (objects: "
                                             f"{', '.join(sorted(kinds)) or 'none'})"))
    return out, not structural


def lint_task(ref: str | Path, backend: str | None = None, replay: bool = True,
              tasks_dir: Path = REPO_TASKS_DIR) -> LintReport:
    """Every problem of the task at ``ref`` (folder, task.yaml or name). A missing task raises."""
    task_file = resolve_task_file(ref, tasks_dir)
    display = _display(task_file)
    report = LintReport(task=task_file.parent.name)
    try:
        task = load_task(task_file)
    except MomagenError as exc:
        report.problems.append(_problem_from(exc, display, task_file))
        return report
    report.task, report.phases = task.name, len(task.phases)
    demo = None
    try:
        demo = load_demo(task.source_demo)
    except MomagenError as exc:
        msg = exc.args[0] if exc.args else str(exc)
        report.problems.append(Problem(display, "source_demo", f"cannot be read: {msg}"))
    report.steps = demo.num_steps if demo is not None else None
    report.problems += check_annotation(task, report.steps, display)
    if demo is None:
        return report
    demo_problems, replayable = check_demo(task, demo, display)
    report.problems += demo_problems
    report.problems += check_grasps(task, demo, display)
    if replay and replayable:
        try:
            result = replay_demo(demo, task, backend)
        except MomagenError as exc:
            report.problems.append(Problem(display, "source_demo", f"cannot be replayed: {exc}"))
            return report
        report.replay = result
        if not result.success:
            report.problems.append(Problem(display, "success", f"the source demo does not replay to success: "
                                                               f"{result.reason}"))
        if result.max_deviation_m > DRIFT_TOLERANCE_M:
            report.problems.append(Problem(display, "source_demo", f"open-loop replay drifts from the recording: an "
                                                                   f"object is {result.max_deviation_m:.3f} m off at "
                                                                   f"step {result.deviation_step} (recorded with other "
                                                                   "backend settings, or a non-deterministic backend)"))
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m momagen.lint", description="Check a task's files and source demo.")
    parser.add_argument("task", help="task folder (tasks/<name>), its task.yaml, or a task name")
    parser.add_argument("--backend", default=None, help="simulator backend for the replay (default: the demo's)")
    parser.add_argument("--no-replay", action="store_true", help="skip the replay of the source demo")
    args = parser.parse_args(argv)
    report = lint_task(args.task, args.backend, replay=not args.no_replay)
    for problem in report.problems:
        print(problem)
    if report.ok:
        replayed = "replay success" if report.replay is not None else "replay skipped"
        print(f"OK: {report.task} ({report.phases} phases, {report.steps} steps, {replayed})")
        return 0
    print(f"{len(report.problems)} problem{'s' if len(report.problems) != 1 else ''} in task {report.task}",
          file=sys.stderr)
    return 1
