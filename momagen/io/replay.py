"""``python -m momagen.replay FILE.hdf5 [--demo N] [--video out.mp4] [--backend pybullet] [--task T]``

Replays one demo of a file (a task's source demo or a generated dataset, see :mod:`momagen.io.demos`)
open loop: the demo's exact initial scene is loaded into the backend with the file's backend
settings, the recorded actions are applied one per control step and the task's success predicate is
updated after each. Prints one verdict line and a JSON summary; exits 0 on success, 1 on failure,
2 on a user error (missing file, unknown task).

The task comes from ``--task``, else the file's ``task_path`` attribute if that file exists, else
its ``task`` name in ``tasks/``. With ``--video`` it writes the robot's cameras (eyes, left wrist, right wrist; 256 x 256 each)
beside a third-person view that follows the base, one frame every ``--frame-every`` steps.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from momagen.cli import ArgumentParser, count, index
from momagen.errors import SpecError
from momagen.io.demos import Demo, load_demo, pose7, scene_from_data
from momagen.io.video import SideBySideVideo
from momagen.sim_backends import BackendConfig, make_backend
from momagen.sim_backends.base import GRASP_MODES
from momagen.taskspec.predicates import make_checker
from momagen.taskspec.task import TaskSpec, load_task
from momagen.world.scene import SceneSpec

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReplayResult:
    """Outcome of an open-loop replay.

    ``backend`` is the backend it ran on (by default the one the file was made with).
    ``final_object_poses`` holds each recorded object's pose (7: position m, quaternion xyzw) after
    the last action; ``max_deviation_m`` is the largest distance between a replayed and the recorded
    object position over all steps (NaN if the demo recorded no objects), at ``deviation_step``."""

    task: str
    demo: str
    backend: str
    success: bool
    reason: str
    steps: int
    first_success_step: int | None
    final_q: np.ndarray
    final_object_poses: dict[str, np.ndarray]
    max_deviation_m: float
    deviation_step: int
    dust: dict[str, Any] | None
    video: str | None
    elapsed_s: float

    def summary(self) -> dict[str, Any]:
        """JSON-able summary (what the CLI prints)."""
        return {"task": self.task, "demo": self.demo, "backend": self.backend, "success": self.success, "reason": self.reason,
                "steps": self.steps, "first_success_step": self.first_success_step,
                "final_object_poses": {n: [round(float(v), 5) for v in p] for n, p in self.final_object_poses.items()},
                "max_deviation_m": None if np.isnan(self.max_deviation_m) else round(self.max_deviation_m, 5),
                "deviation_step": self.deviation_step, "dust": self.dust, "video": self.video,
                "elapsed_s": round(self.elapsed_s, 2)}


def task_for_demo(demo: Demo, override: str | Path | None = None) -> TaskSpec:
    """The task a demo belongs to: ``override``, else its ``task_path`` if it exists, else its ``task`` name."""
    if override is not None:
        return load_task(override)
    task_path = demo.attrs.get("task_path") or ""
    if task_path and Path(task_path).is_file():
        return load_task(task_path)
    name = demo.attrs.get("task")
    if not name:
        raise SpecError(str(demo.path), "task", "the file names no task; pass one with --task")
    return load_task(str(name))


def scene_for_demo(demo: Demo) -> SceneSpec:
    """The demo's exact initial scene: the task's bodies at the demo's initial poses, plus any body the
    demo added (D2 obstacles, clutter).

    It is rebuilt from the demo's own scene description rather than from the task file with poses
    swapped in, so that the poses are bit-identical to what the recording loaded (the replay then
    retraces it exactly), bodies are created in the recording's order, and an old dataset still
    replays after the task file changes. :func:`momagen.authoring.lint.check_demo` checks the two agree."""
    return scene_from_data(demo.scene, f"{demo.path}:data/{demo.name}.attrs.scene")


def backend_config_for(demo: Demo) -> BackendConfig:
    return BackendConfig.from_recorded(dict(demo.attrs.get("backend_config") or {}),
                                       where=f"{demo.path}: backend_config")


def check_actions(demo: Demo, task: TaskSpec) -> None:
    """The demo's actions fit the task's robot and are finite; else a :class:`SpecError` naming the
    file, the demo and the first bad step."""
    where = f"data/{demo.name}/actions"
    dim = task.robot.action_dim
    if demo.actions.ndim != 2 or demo.actions.shape[1] != dim:
        raise SpecError(str(demo.path), where, f"has shape {demo.actions.shape}, expected (T, {dim}) for robot "
                                               f"{task.robot.name}")
    bad = np.flatnonzero(~np.isfinite(demo.actions).all(axis=1))
    if bad.size:
        raise SpecError(str(demo.path), f"{where}[{bad[0]}]", f"step {bad[0]} is not finite: {demo.actions[bad[0]]}")


def check_video_path(path: Path) -> None:
    """``path`` can be written (its folder made): checked before a replay, not after it."""
    existed = path.exists()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "ab"):
            pass
        if not existed:
            path.unlink()
    except OSError as exc:
        raise SpecError(path, None, f"the video cannot be written there ({exc.strerror or exc})") from None


def replay_demo(demo: Demo, task: TaskSpec, backend_name: str | None = None, video: str | Path | None = None,
                config: BackendConfig | None = None, frame_every: int = 2) -> ReplayResult:
    """Replay ``demo`` open loop in a new backend (``backend_name``, default the one the file was made
    with, its ``backend`` attribute) and evaluate ``task``'s success predicate."""
    t0 = time.perf_counter()
    check_actions(demo, task)
    backend_name = backend_name or str(demo.attrs.get("backend") or "pybullet")
    made_with = backend_config_for(demo)
    config = config or made_with
    if config.grasp_mode != made_with.grasp_mode:
        # Warned, not refused: replaying with the other grasp model is how a user measures what the
        # data is worth under real contacts (it is what bench_replay --grasp-mode does).
        log.warning("%s:%s was made with %s grasps and is replayed with %s grasps: where the recording relied on %s, "
                    "objects may slip or drop, and the verdict describes %s grasping, not the recording",
                    demo.path, demo.name, made_with.grasp_mode, config.grasp_mode,
                    "an assisted joint" if made_with.grasp_mode == "assisted" else "finger friction",
                    config.grasp_mode)
    checker = make_checker(task)
    writer = None
    names = demo.object_names
    with make_backend(backend_name, task.robot, config) as backend:
        recorded_solver = demo.attrs.get("solver")
        if recorded_solver and backend_name == demo.attrs.get("backend") and \
                recorded_solver != backend.solver_settings(config):
            log.warning("%s:%s was made with solver %s and is replayed with %s (this code maps the settings "
                        "differently): the replay is not the recording's physics", demo.path, demo.name,
                        recorded_solver, backend.solver_settings(config))
        backend.load_scene(scene_for_demo(demo))
        q0 = demo.obs.q[0]
        if np.max(np.abs(backend.joint_positions() - q0)) > 1e-6:
            log.warning("%s starts away from the scene's robot start; teleporting the robot to it", demo.name)
            backend.set_robot_q(q0)
        checker.reset(backend)
        if video is not None:
            writer = SideBySideVideo(video, round(config.control_hz / frame_every))
        recorded = [demo.obs.object_poses[n][:, :3] for n in names]
        final_rec = [demo.final.object_poses[n][0, :3] for n in names]
        worst, worst_step = (np.nan if not names else 0.0), -1
        try:
            for t, action in enumerate(demo.actions):
                backend.step(action)
                checker.update(backend)
                for i, n in enumerate(names):
                    ref = recorded[i][t + 1] if t + 1 < demo.num_steps else final_rec[i]
                    d = float(np.linalg.norm(backend.object_pose(n)[:3, 3] - ref))
                    if d > worst:
                        worst, worst_step = d, t + 1
                if writer is not None and (t + 1) % frame_every == 0:
                    writer.add(backend)
        finally:
            if writer is not None:
                writer.close()
        final_q = backend.joint_positions()
        final_poses = {n: pose7(backend.object_pose(n)) for n in names}
    dust = checker.dust_state
    return ReplayResult(task=task.name, demo=demo.name, backend=backend_name, success=checker.success(), reason=checker.reason(),
                        steps=demo.num_steps, first_success_step=checker.first_success_step, final_q=final_q,
                        final_object_poses=final_poses, max_deviation_m=float(worst), deviation_step=worst_step,
                        dust=dust.to_dict() if dust is not None else None,
                        video=str(video) if video is not None else None, elapsed_s=time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m momagen.replay",
                            description="Replay a demo open loop and check the task's success.")
    parser.add_argument("file", type=Path, help="a demo file (HDF5, robomimic layout)")
    parser.add_argument("--demo", type=index, default=0, help="index i of data/demo_i (default 0)")
    parser.add_argument("--video", type=Path, default=None, help="write an mp4 of the replay here")
    parser.add_argument("--backend", default=None, help="simulator backend (default: the one the file was made with)")
    parser.add_argument("--task", default=None, help="task name or folder (default: from the file)")
    parser.add_argument("--frame-every", type=count, default=2, help="video frame every N steps (default 2: 15 fps)")
    parser.add_argument("--grasp-mode", choices=GRASP_MODES, default=None,
                        help="replay with this grasp model (default: the one the file was made with; another one is warned about)")
    args = parser.parse_args(argv)
    demo = load_demo(args.file, args.demo)
    if args.video is not None:
        check_video_path(args.video)
    task = task_for_demo(demo, args.task)
    config = backend_config_for(demo)
    if args.grasp_mode is not None:
        config = replace(config, grasp_mode=args.grasp_mode)
    result = replay_demo(demo, task, args.backend, args.video, config=config, frame_every=args.frame_every)
    verdict = "SUCCESS" if result.success else "FAILURE"
    print(f"{verdict}: {result.task} {args.file}:{demo.name} replayed open loop for {result.steps} steps: "
          f"{result.reason}")
    print(json.dumps({"file": str(args.file), **result.summary()}))
    return 0 if result.success else 1
