"""``python -m momagen.search``: generate demonstrations of a task from its one source demo.

    python -m momagen.search --task put_dishes_away [--level D0|D1|D2] [--num-demos N]
        [--max-attempts M] [--seed S] [--method NAME] [--backend NAME] [--config FILE]
        [--out DIR] [--rerun] [--keep-failed [--video]] [--attempt I] [--list-methods]
        [--obs [rgb,depth,seg,pointcloud] [--obs-cameras CAM ...] [--obs-size PX] [--obs-every K]
         [--obs-points N] [--obs-voxel M]]

Writes ``DIR/dataset.hdf5`` (robomimic layout, every successful demo flushed as it completes),
``DIR/stats.json`` (success rate, visibility, failures by class, time by component, each attempt's
failures tallied by cause) and, with ``--rerun``, ``DIR/search.rrd`` (one blueprint tab per attempt;
``python -m momagen.explain DIR`` prints the same summaries). With ``--keep-failed`` each failed
attempt's longest execution goes to ``DIR/failed.hdf5`` (and with ``--video`` to
``DIR/failed/attempt_<i>.mp4``). With ``--obs`` every kept demo also gets the camera images and
point cloud that ``python -m momagen.render_obs`` would add (the same keys and values, by
:func:`momagen.obs.render_group`), rendered from its states right after it is written and flushed
with them; an interruption while rendering removes that demo. Attempt ``i`` uses the generator
``default_rng([seed, i])`` for everything it samples, so ``--attempt i`` re-runs that one attempt alone.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import time
from collections import Counter
from contextlib import nullcontext
from dataclasses import dataclass, field, replace
from datetime import datetime
from pathlib import Path

import numpy as np
from tqdm import tqdm

from momagen.cli import run
from momagen.errors import MomagenError, UnknownNameError
from momagen.io.demos import DatasetInfo, Demo, DemoWriter, StepRecorder, load_demo, read_attrs, scene_from_data, scene_to_dict
from momagen.io.replay import replay_demo
from momagen.obs import CAMERAS, MODALITIES, VOXEL_M, RenderSettings, check_cameras, render_group
from momagen.planning.kinematics import Kinematics
from momagen.sim_backends import BackendConfig, SimBackend, available_backends, make_backend
from momagen.tamp import source, visibility
from momagen.tamp.config import GenerationConfig, load_config
from momagen.tamp.constraints import CONSTRAINTS
from momagen.tamp.generator import Attempt, AttemptResult
from momagen.tamp.methods import METHODS, Method, get_method
from momagen.tamp.search_log import SearchLog
from momagen.tamp.tree import COMPONENTS, FAILURES
from momagen.taskspec.levels import LEVELS
from momagen.taskspec.predicates import make_checker
from momagen.taskspec.randomize import sample_scene
from momagen.taskspec.task import TaskSpec, load_task

log = logging.getLogger("momagen.search")


@dataclass
class RunStats:
    task: str
    level: str
    method: str
    backend: str
    seed: int
    grasp_mode: str  # "physical" or "assisted": how the backend held objects while generating
    renderer: str = ""  # what rendered the cameras (SimBackend.renderer): visibility is measured on its images
    attempts: int = 0
    successes: int = 0
    failures: Counter = field(default_factory=Counter)
    visibility_per_demo: list[float] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=lambda: dict.fromkeys(COMPONENTS, 0.0))
    started: float = field(default_factory=time.perf_counter)
    attempt_log: list[dict] = field(default_factory=list)

    def add(self, index: int, result: AttemptResult, extra_s: float, visibility_nav: float | None = None) -> None:
        self.attempts += 1
        if result.success:
            self.successes += 1
            self.visibility_per_demo.append(visibility_nav)
        else:
            self.failures[result.failure or "timeout"] += 1
        seconds = dict.fromkeys(COMPONENTS, 0.0) | dict(result.seconds)
        seconds["other"] += extra_s
        for k, v in seconds.items():
            self.seconds[k] += v
        self.attempt_log.append({"attempt": index, "success": result.success, "failure": result.failure,
                                 "phase": result.failure_phase, "reason": result.reason, "steps": result.steps,
                                 "visibility_nav": visibility_nav, "tally": result.tally,
                                 "seconds": {k: round(v, 3) for k, v in seconds.items()}})

    def to_dict(self) -> dict:
        total = time.perf_counter() - self.started
        vis = self.visibility_per_demo
        return {"task": self.task, "level": self.level, "method": self.method, "backend": self.backend,
                "renderer": self.renderer, "grasp_mode": self.grasp_mode, "seed": self.seed, "attempts": self.attempts,
                "successes": self.successes,
                "success_rate": self.successes / self.attempts if self.attempts else 0.0,
                "visibility_nav": {"mean": float(np.mean(vis)) if vis else None, "per_demo": vis},
                "failures": {k: self.failures.get(k, 0) for k in FAILURES},
                "time": {"total_s": round(total, 2),
                         "per_success_s": round(total / self.successes, 2) if self.successes else None,
                         "by_component": {k: round(v, 3) for k, v in self.seconds.items()}},
                "attempt_log": self.attempt_log}


def replay_and_measure(backend: SimBackend, task: TaskSpec, demo: Demo, result: AttemptResult,
                       config: GenerationConfig) -> tuple[Demo | None, float, str]:
    """Re-run ``demo``'s actions open loop from its initial scene (no saves), record that run, and
    measure the paper's navigation visibility on it: the fraction of navigation frames (every
    ``nav_visibility_every``-th is rendered, at the eyes camera's resolution) whose eyes segmentation
    shows the target."""
    backend.load_scene(scene_from_data(demo.scene))
    checker = make_checker(task)
    checker.reset(backend)
    recorder = StepRecorder(backend, task.robot)
    nav_frames = {}
    for start, end, target in result.nav_steps:
        for t in range(start, end, max(1, config.nav_visibility_every)):
            if target:
                nav_frames[t] = target
    seen = []
    for t, action in enumerate(demo.actions):
        if t in nav_frames:
            image = backend.render(task.robot.head_camera)
            seen.append(visibility.segmentation_visible(image, backend.object_id(nav_frames[t])))
        recorder.record(action)
        checker.update(backend)
    if not checker.success():
        return None, float("nan"), checker.reason()
    return recorder.finish(annotation=demo.annotation, success=True), float(np.mean(seen)) if seen else 1.0, ""


def keep_failed(writer: DemoWriter, task: TaskSpec, index: int, result: AttemptResult, video_dir: Path | None,
                backend: str, backend_config: BackendConfig) -> None:
    """Append attempt ``index``'s longest failed execution to ``writer``, with why it failed as group
    attributes; with ``video_dir``, film it there by replaying its actions open loop from its scene."""
    run_ = result.failed_run
    name = writer.append(run_, {"attempt": index, "failure": str(result.failure), "reason": result.reason,
                                "failure_phase": -1 if result.failure_phase is None else int(result.failure_phase)})
    if video_dir is not None:
        video_dir.mkdir(parents=True, exist_ok=True)
        run_.name = name
        replay_demo(run_, task, backend, video=video_dir / f"attempt_{index:04d}.mp4", config=backend_config)


OBS_FLAGS = {"modalities": "--obs", "cameras": "--obs-cameras", "size": "--obs-size", "every": "--obs-every",
             "points": "--obs-points", "voxel_m": "--obs-voxel"}


def render_kept(writer: DemoWriter, name: str, demo: Demo, task: TaskSpec, settings: RenderSettings) -> None:
    """Render the observations of demo ``name``, just appended by ``writer``, into its group and flush.

    If that fails or is interrupted, the demo is removed again (and flushed), so that the file never
    holds a demo whose observations are incomplete; the error is re-raised."""
    data = writer.file["data"]
    try:
        render_group(data[name], replace(demo, attrs=read_attrs(data.attrs), name=name, path=writer.path), task,
                     settings)
    except BaseException:
        data.attrs["total"] = int(data.attrs["total"]) - demo.num_steps
        del data[name]
        writer.file.flush()
        raise
    writer.file.flush()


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


def list_methods() -> str:
    """Each method's constraints (hard/soft/-) and strategies, in the shape of the paper's Table 1."""
    columns = [*CONSTRAINTS, "base", "approach"]
    rows = [{"method": m.name, **m.table_row(), "base": m.base, "approach": m.approach} for m in METHODS.values()]
    widths = {c: max(len(c), *(len(r[c]) for r in rows)) for c in ["method", *columns]}
    return "\n".join(" ".join(r[c].ljust(widths[c]) for c in ["method", *columns]).rstrip()
                     for r in [dict(zip(widths, widths)), *rows])


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m momagen.search", description=__doc__.split("\n")[0])
    parser.add_argument("--task")
    parser.add_argument("--level", default="D0")
    parser.add_argument("--num-demos", type=int, default=10)
    parser.add_argument("--max-attempts", type=int, default=None, help="default: 3 x num-demos")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--method", default="momagen")
    parser.add_argument("--backend", default=None,
                        help=f"simulator backend ({', '.join(available_backends())}; default: the config's backend:, "
                             "else pybullet)")
    parser.add_argument("--config", type=Path, default=None, help="YAML of GenerationConfig settings")
    parser.add_argument("--out", type=Path, default=None, help="default outputs/<task>/<level>/<time>")
    parser.add_argument("--rerun", action="store_true", help="write DIR/search.rrd with every search node")
    parser.add_argument("--keep-failed", action="store_true",
                        help="write each failed attempt's longest execution to DIR/failed.hdf5")
    parser.add_argument("--video", action="store_true", help="with --keep-failed: an mp4 per failed attempt in DIR/failed/")
    parser.add_argument("--attempt", type=int, default=None, help="re-run only attempt I of this seed")
    parser.add_argument("--first-attempt", type=int, default=0,
                        help="index of the first attempt (to split one seed's attempts across processes)")
    parser.add_argument("--list-methods", action="store_true", help="print each method's constraints and exit")
    obs = parser.add_argument_group(
        "observations", "render each kept demo's camera observations into dataset.hdf5 as it is written: the keys "
                        "of python -m momagen.render_obs (obs/<camera>_rgb, _depth, _seg, obs/pointcloud_*, obs_steps)")
    obs.add_argument("--obs", nargs="?", const="rgb,depth,seg", default=None, metavar="LIST",
                     help=f"comma-separated, of {','.join(MODALITIES)} (no LIST: rgb,depth,seg), "
                          "e.g. --obs rgb,depth,seg,pointcloud")
    obs.add_argument("--obs-cameras", nargs="+", default=list(CAMERAS), metavar="CAM",
                     help="robot cameras (default: all three)")
    obs.add_argument("--obs-size", type=int, default=128, metavar="PX", help="image width and height (default 128)")
    obs.add_argument("--obs-every", type=int, default=1, metavar="K", help="render every K-th step (default 1: all)")
    obs.add_argument("--obs-points", type=int, default=4096, metavar="N", help="points per point cloud (default 4096)")
    obs.add_argument("--obs-voxel", type=float, default=VOXEL_M, metavar="M",
                     help=f"point-cloud voxel (m) before farthest-point sampling (default {VOXEL_M}; 0: none)")
    args = parser.parse_args()
    if args.list_methods:
        print(list_methods())
        return 0
    if not args.task:
        parser.error("--task is required")
    if args.video and not args.keep_failed:
        parser.error("--video needs --keep-failed (it films the failed attempts)")
    obs_options = [flag for flag in OBS_FLAGS.values() if flag != "--obs"
                   and getattr(args, flag[2:].replace("-", "_")) != parser.get_default(flag[2:].replace("-", "_"))]
    if args.obs is None and obs_options:
        parser.error(f"{obs_options[0]} needs --obs (it says how the kept demos' observations are rendered)")
    task = load_task(args.task)
    obs_settings = None
    if args.obs is not None:
        obs_settings = RenderSettings.from_modalities(
            args.obs, OBS_FLAGS, cameras=tuple(args.obs_cameras), size=args.obs_size, every=args.obs_every,
            points=args.obs_points, voxel_m=args.obs_voxel)
        check_cameras(task.robot, obs_settings.cameras)
    if args.level not in LEVELS:
        raise UnknownNameError("level", args.level, LEVELS)
    method: Method = get_method(args.method)
    config = load_config(args.config)
    config = replace(config, backend=config.backend_name(args.backend))  # the flag wins over the file
    args.backend = config.backend
    out = args.out or Path("outputs") / task.name / args.level / datetime.now().strftime("%Y%m%d-%H%M%S")
    if out.exists() and any(out.iterdir()):
        raise MomagenError(f"output folder {out} already exists and is not empty; choose another --out or remove it")
    out.mkdir(parents=True, exist_ok=True)
    if not task.source_demo.is_file():
        raise MomagenError(f"task {task.name} has no source demo at {task.source_demo}; record one first")
    source_demo = load_demo(task.source_demo)
    phases = source.segment_source(source_demo, task)
    backend_config = task.backend_config(**config.backend_overrides())
    max_attempts = args.max_attempts or 3 * args.num_demos
    indices = [args.attempt] if args.attempt is not None else range(args.first_attempt,
                                                                     args.first_attempt + max_attempts)

    recorder = None
    if args.rerun:
        from momagen.io.rerun_log import Recorder

        recorder = Recorder(out / "search.rrd", app_id=f"momagen_{task.name}")
    stats = RunStats(task.name, args.level, method.name, args.backend, args.seed, backend_config.grasp_mode)
    info = DatasetInfo(task=task.name, robot=task.robot.name, backend=args.backend,
                       backend_config=backend_config.to_dict(), control_hz=backend_config.control_hz,
                       task_path=str(task.path), level=args.level, method=method.name, seed=args.seed,
                       source_demo=str(task.source_demo), config=config.to_dict(), scene=scene_to_dict(task.scene))

    def on_term(signum, frame):  # SIGTERM: finish the files like Ctrl-C
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    kin = Kinematics(task.robot)
    interrupted = False
    with make_backend(args.backend, task.robot, backend_config) as backend, \
            DemoWriter(out / "dataset.hdf5", info.for_backend(backend)) as writer, \
            (DemoWriter(out / "failed.hdf5", info.for_backend(backend)) if args.keep_failed else nullcontext()) \
            as failed_writer:
        stats.renderer = backend.renderer
        if obs_settings is not None:
            writer.file["data"].attrs["render_obs"] = obs_settings.record(task.pointcloud_crop)
            writer.file.flush()
        bar = tqdm(total=args.num_demos, unit="demo", dynamic_ncols=True, file=sys.stderr)
        try:
            for i in indices:
                if stats.successes >= args.num_demos:
                    break
                t0 = time.perf_counter()
                rng = np.random.default_rng([args.seed, i])
                sample = sample_scene(task, args.level, rng, backend=backend)
                search_log = SearchLog(recorder, f"attempts/{i:04d}", i, kin, sample.scene) if recorder is not None else None
                attempt = Attempt(task, source_demo, phases, sample.scene, backend, kin, method, config, rng, search_log,
                                  keep_failed=args.keep_failed)
                t_setup = time.perf_counter() - t0
                result = attempt.run()
                t1 = time.perf_counter()
                if result.success and result.demo is not None:
                    result.demo.annotation = annotation_for(task, result.marks)
                    demo, vis, why = (replay_and_measure(backend, task, result.demo, result, config)
                                      if config.replay_check else (result.demo, float("nan"), ""))
                    if demo is None:
                        result = AttemptResult(False, "execution", f"the demo did not replay to success open loop: {why}",
                                               None, result.steps, result.seconds, failure_phase=len(phases),
                                               tally=result.tally, failed_run=result.demo)
                    else:
                        name = writer.append(demo)
                        if obs_settings is not None:
                            render_kept(writer, name, demo, task, obs_settings)
                if failed_writer is not None and not result.success and result.failed_run is not None:
                    keep_failed(failed_writer, task, i, result, out / "failed" if args.video else None, args.backend,
                                backend_config)
                if search_log is not None:
                    search_log.finish(attempt.tree, result.success, result.failure, result.failure_phase, result.reason,
                                      result.tally)
                stats.add(i, result, t_setup + time.perf_counter() - t1, vis if result.success else None)
                if result.success:
                    bar.update(1)
                bar.set_postfix(attempts=stats.attempts, rate=f"{stats.successes / stats.attempts:.2f}")
                (out / "stats.json").write_text(json.dumps(stats.to_dict(), indent=2))
        except KeyboardInterrupt:
            interrupted = True
        finally:
            bar.close()
            (out / "stats.json").write_text(json.dumps(stats.to_dict(), indent=2))
            if recorder is not None:
                recorder.close()
    print(f"{stats.successes}/{stats.attempts} successful demos -> {out / 'dataset.hdf5'}")
    print(f"stats: {out / 'stats.json'}" + (f", recording: {out / 'search.rrd'} (rerun {out / 'search.rrd'})"
                                             if args.rerun else ""))
    if args.keep_failed:
        print(f"failed attempts: {out / 'failed.hdf5'}" + (f", videos in {out / 'failed'}" if args.video else ""))
    return 130 if interrupted else 0


if __name__ == "__main__":
    run(main)
