"""One attempt of a generation run, the unit of work every executor runs.

Attempt ``i`` of a run with seed ``s`` uses the generator ``default_rng([s, i])`` for everything it
samples, in a backend whose scene it loads itself, so its outcome depends on ``(s, i)`` and the
run's settings only: not on the process, the machine or the attempts run before it there. An
executor may therefore run attempts anywhere and in any order; the writer in
:mod:`momagen.search` takes their outcomes in attempt order, which makes the dataset the same
whatever the executor and the number of workers.

A successful search's own execution is the demo kept. Its navigation visibility is measured on
that pass's recorded states (:func:`kept_visibility`). The successes whose pass the backend cannot
vouch for (``SimBackend.pass_repeats``) and a sample of the others, drawn per attempt from
``[s, i, AUDIT_STREAM]`` at the config's ``replay_audit`` rate, are re-run open loop from the
initial scene (:func:`replay_audit`): one that does not reach success that way fails the attempt,
and every audit reports how far the re-run strayed from the kept pass.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from momagen.io.demos import Demo, load_demo, scene_from_data
from momagen.io.rerun_log import RecordingBuffer
from momagen.planning.kinematics import Kinematics
from momagen.sim_backends import SimBackend, make_backend
from momagen.tamp import source, visibility
from momagen.tamp.config import GenerationConfig
from momagen.tamp.generator import Attempt, AttemptResult
from momagen.tamp.methods import get_method
from momagen.tamp.search_log import SearchLog
from momagen.taskspec.predicates import make_checker
from momagen.taskspec.randomize import sample_scene
from momagen.taskspec.task import TaskSpec, load_task

AUDIT_STREAM = 7919
"""Third entry of the seed of the draw that picks attempt ``i`` for the replay audit."""

WORKER_LOST = "worker_lost"
"""Failure class of an attempt whose worker died (was killed, crashed) twice while running it."""


@dataclass(frozen=True)
class RunSpec:
    """What a worker needs to run any attempt of a run (plain data: it is sent to other processes)."""

    task_path: str
    level: str
    method: str
    backend: str
    seed: int
    config: dict[str, Any]
    keep_failed: bool = False
    rerun: bool = False

    @classmethod
    def of(cls, task: TaskSpec, level: str, method: str, backend: str, seed: int, config: GenerationConfig,
           keep_failed: bool, rerun: bool = False) -> RunSpec:
        return cls(str(task.path), level, method, backend, seed, asdict(config), keep_failed, rerun)


@dataclass
class AttemptOutcome:
    """What attempt ``index`` produced: ``result`` (its demo, when successful, is the search's pass
    to keep), the navigation visibility of that demo, the seconds spent outside the search, the
    replay audit's findings (None: not audited) and, when the run is recorded, the attempt's search
    log (replayed into the run's recording by the writer)."""

    index: int
    result: AttemptResult
    visibility_nav: float | None
    extra_s: float
    recording: RecordingBuffer | None = None
    audit: dict[str, Any] | None = None


def annotation_for(task: TaskSpec, marks: list[dict[str, tuple[int, int, int]]]) -> dict:
    phases = []
    for phase, mark in zip(task.phases, marks):
        entry: dict = {"type": phase.type}
        for side, a in phase.arms.items():
            if a is None or side not in mark:
                entry[side] = None
                continue
            _, mp_end, end = mark[side]
            entry[side] = {"object_ref": a.object_ref, "attached_obj": a.attached_obj, "mp_end_step": int(mp_end),
                           "subtask_term_step": int(end), "retract_type": a.retract_type,
                           "symmetric_object": a.symmetric_object}
        phases.append(entry)
    return {"phases": phases}


def navigation_frames(nav_steps: list[tuple[int, int, str | None]], every: int) -> dict[int, str]:
    """Step -> target of the navigation frames the metric renders: every ``every``-th step of each
    drive that has a target."""
    return {t: target for start, end, target in nav_steps if target for t in range(start, end, every)}


def kept_visibility(backend: SimBackend, task: TaskSpec, demo: Demo, nav_steps: list[tuple[int, int, str | None]],
                    config: GenerationConfig) -> float:
    """The paper's navigation visibility of ``demo`` (a run of ``backend``'s current scene): the
    share of navigation frames (every ``nav_visibility_every``-th) whose eyes segmentation, at the
    camera's resolution, shows the target, on the recorded states themselves
    (:func:`~momagen.tamp.visibility.recorded_navigation_visibility`); 1.0 without such frames."""
    frames = navigation_frames(nav_steps, config.nav_visibility_every)
    seen = visibility.recorded_navigation_visibility(backend, task.robot, demo.obs.q, demo.obs.object_poses, frames)
    return float(np.mean(seen)) if seen else 1.0


def replay_audit(backend: SimBackend, task: TaskSpec, demo: Demo) -> dict[str, Any]:
    """Re-run ``demo``'s actions open loop from its initial scene (no saves, no renders) and judge
    the end as the search did. ``{"ok", "reason", "max_q_diff", "max_object_diff_m"}``: success,
    the predicate's reason when not, and the largest difference from the demo's recorded states
    over every step (joint positions in rad or m, object positions in m)."""
    backend.load_scene(scene_from_data(demo.scene))
    checker = make_checker(task)
    checker.reset(backend)
    # the recorded state after each action: obs rows 1.. and then the final one
    q_after = np.vstack([demo.obs.q[1:], demo.final.q])
    at_after = {name: np.vstack([poses[1:, :3], demo.final.object_poses[name][:, :3]])
                for name, poses in demo.obs.object_poses.items()}
    q_diff = obj_diff = 0.0
    for t, action in enumerate(demo.actions):
        backend.step(action)
        checker.update(backend)
        q_diff = max(q_diff, float(np.max(np.abs(backend.joint_positions() - q_after[t]))))
        for name, positions in at_after.items():
            obj_diff = max(obj_diff, float(np.linalg.norm(backend.object_pose(name)[:3, 3] - positions[t])))
    ok = checker.success()
    return {"ok": bool(ok), "reason": "" if ok else checker.reason(), "max_q_diff": round(q_diff, 6),
            "max_object_diff_m": round(obj_diff, 6)}


def audited(seed: int, index: int, rate: float) -> bool:
    """Whether attempt ``index`` of a run with ``seed`` is replayed by the audit at ``rate`` (one draw
    of its own stream: the same attempts whatever the executor)."""
    return float(np.random.default_rng([seed, index, AUDIT_STREAM]).random()) < rate  # in [0, 1): all at 1, none at 0


class AttemptRunner:
    """Runs attempts of one run in its own backend (:meth:`run`), one at a time.

    Built in the writing process from the objects it already loaded, or in a worker by
    :meth:`from_spec`. With ``rerun`` every attempt's search tree is logged to a
    :class:`~momagen.io.rerun_log.RecordingBuffer` sent back with its outcome."""

    def __init__(self, task: TaskSpec, level: str, method: str, backend_name: str, seed: int,
                 config: GenerationConfig, keep_failed: bool = False, rerun: bool = False,
                 source_demo: Demo | None = None, phases: tuple[source.PhaseSegments, ...] | None = None) -> None:
        self.task, self.level, self.seed, self.config = task, level, seed, config
        self.method = get_method(method)
        self.keep_failed, self.rerun = keep_failed, rerun
        self.source_demo = source_demo if source_demo is not None else load_demo(task.source_demo)
        self.phases = phases if phases is not None else source.segment_source(self.source_demo, task)
        self.kin = Kinematics(task.robot)
        self._backend_cm = make_backend(backend_name, task.robot, task.backend_config(**config.backend_overrides()))
        self.backend = self._backend_cm.__enter__()

    @classmethod
    def from_spec(cls, spec: RunSpec) -> AttemptRunner:
        return cls(load_task(spec.task_path), spec.level, spec.method, spec.backend, spec.seed,
                   GenerationConfig(**spec.config), spec.keep_failed, spec.rerun)

    def run(self, i: int) -> AttemptOutcome:
        """Attempt ``i``: sample its scene, search, measure a found demo's visibility and audit it."""
        task, backend, config = self.task, self.backend, self.config
        t0 = time.perf_counter()
        rng = np.random.default_rng([self.seed, i])
        sample = sample_scene(task, self.level, rng, backend=backend)
        recording = RecordingBuffer() if self.rerun else None
        search_log = (SearchLog(recording, f"attempts/{i:04d}", i, self.kin, sample.scene)
                      if recording is not None else None)
        attempt = Attempt(task, self.source_demo, self.phases, sample.scene, backend, self.kin, self.method, config,
                          rng, search_log, keep_failed=self.keep_failed)
        t_setup = time.perf_counter() - t0
        result = attempt.run()
        t1 = time.perf_counter()
        vis, audit = None, None
        if result.success and result.demo is not None:
            result.demo.annotation = annotation_for(task, result.marks)
            vouched = backend.pass_repeats
            vis = kept_visibility(backend, task, result.demo, result.nav_steps, config)
            t2 = time.perf_counter()
            result.parts["renders"] += t2 - t1
            if config.replay_audit > 0 and (not vouched or audited(self.seed, i, config.replay_audit)):
                audit = replay_audit(backend, task, result.demo) | {"vouched": vouched}
                result.parts["replay_check"] = time.perf_counter() - t2
                if not audit["ok"]:
                    parts = result.parts  # the search's pass is not kept after all
                    parts["simulation_abandoned"] += parts["simulation_kept"]
                    parts["simulation_kept"] = 0.0
                    result = AttemptResult(False, "execution", "the demo did not replay to success open loop: "
                                           f"{audit['reason']}", None, result.steps, result.seconds,
                                           failure_phase=len(self.phases), tally=result.tally,
                                           failed_run=result.demo, parts=parts)
                    vis = None
        if search_log is not None:
            search_log.finish(attempt.tree, result.success, result.failure, result.failure_phase, result.reason,
                              result.tally)
        result.tree = {}  # the search tree stays in the worker (and the recording): it is not sent back
        parts = result.parts
        parts["replay_check"] = parts.get("replay_check", 0.0)
        parts["rest"] = time.perf_counter() - t0 - sum(parts.values())
        return AttemptOutcome(i, result, vis, t_setup + time.perf_counter() - t1, recording, audit)

    def close(self) -> None:
        self._backend_cm.__exit__(None, None, None)


def lost_outcome(i: int, why: str) -> AttemptOutcome:
    """The outcome recorded for attempt ``i`` when its worker died running it."""
    return AttemptOutcome(i, AttemptResult(False, WORKER_LOST, why, None, 0, {}), None, 0.0)
