"""``python -m momagen.search``: generate demonstrations of a task from its one source demo.

    python -m momagen.search --task put_dishes_away [--level D0|D1|D2] [--num-demos N]
        [--max-attempts M] [--seed S] [--method NAME] [--backend NAME] [--config FILE]
        [--out DIR [--resume]] [--rerun] [--keep-failed [--video]] [--attempt I] [--list-methods]
        [--executor local|ray [--ray-address auto|HOST:PORT]] [--workers N]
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

Every argument and the config are checked before ``DIR`` is created; ``DIR`` is locked while the
run writes (a second run on it is refused). SIGINT and SIGTERM stop the run at the next safe point
(a demo being appended is finished first) with exit code 130; the dataset then holds whole demos
only, as after ``kill -9`` or a crash. ``--resume`` continues such a run in ``DIR`` with the same
settings: attempts in its ``stats.json`` are kept, a demo whose attempt is not there is dropped,
and the remaining attempts run as they would have, so the dataset and the stats' attempt log end
exactly as an uninterrupted run's (a larger ``--num-demos`` or ``--max-attempts`` extends a run).
With ``--rerun`` a resumed session records to the next free ``DIR/search.<k>.rrd``.

``--workers N`` runs N attempts at a time on local processes, ``--executor ray`` on Ray actors
(:mod:`momagen.executors`); this process still writes every file, in attempt order, so the dataset
is the same with any executor and number of workers, and so is ``search.rrd``: each attempt logs
its search where it runs and this process replays the logs into the recording in attempt order.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import textwrap
import time
from collections.abc import Iterator
from contextlib import ExitStack, closing, contextmanager
from dataclasses import replace
from datetime import datetime
from pathlib import Path

import h5py
from tqdm import tqdm

from momagen.cli import EXIT_USER_ERROR, SEED_LIMIT, ArgumentParser, Interrupts, count, index, non_negative_float, run
from momagen.errors import MomagenError, SpecError, UnknownNameError
from momagen.executors.attempt import AttemptOutcome, AttemptRunner, RunSpec
from momagen.executors.local import InProcessExecutor, ProcessPoolAttempts
from momagen.executors.run_stats import RunStats, resume_point, write_stats
from momagen.io.demos import (
    JSON_ATTRS,
    DatasetInfo,
    Demo,
    DemoWriter,
    NoSpaceError,
    demo_index,
    load_demo,
    read_attrs,
    scene_to_dict,
)
from momagen.io.outdir import check_target, claim
from momagen.io.provenance import combined_commits
from momagen.io.replay import replay_demo
from momagen.obs import CAMERAS, MODALITIES, VOXEL_M, RenderSettings, check_cameras, render_group
from momagen.sim_backends import BackendConfig, available_backends, backend_class
from momagen.tamp import source
from momagen.tamp.config import GenerationConfig, load_config
from momagen.tamp.constraints import CONSTRAINTS
from momagen.tamp.generator import AttemptResult
from momagen.tamp.methods import METHODS, Method, get_method
from momagen.taskspec.levels import LEVELS
from momagen.taskspec.task import TaskSpec, load_task

log = logging.getLogger("momagen.search")

# Attributes of a dataset that a resumed run must share with the command resuming it.
RESUME_KEYS = ("format", "task", "robot", "backend", "backend_config", "control_hz", "level", "method", "seed",
               "config", "scene")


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


def obs_filler(writer: DemoWriter, demo: Demo, task: TaskSpec, settings: RenderSettings):
    """What :meth:`DemoWriter.append` calls to render ``demo``'s observations into its group before
    the demo is put in place (an interruption while rendering leaves no demo behind)."""
    def fill(group: h5py.Group, name: str) -> None:
        render_group(group, replace(demo, attrs=read_attrs(writer.file["data"].attrs), name=name, path=writer.path),
                     task, settings)

    return fill


def list_methods() -> str:
    """Each method's constraints (hard/soft/-) and strategies, in the shape of the paper's Table 1."""
    columns = [*CONSTRAINTS, "base", "approach"]
    rows = [{"method": m.name, **m.table_row(), "base": m.base, "approach": m.approach} for m in METHODS.values()]
    widths = {c: max(len(c), *(len(r[c]) for r in rows)) for c in ["method", *columns]}
    return "\n".join(" ".join(r[c].ljust(widths[c]) for c in ["method", *columns]).rstrip()
                     for r in [dict(zip(widths, widths)), *rows])


def parse_args(argv: list[str] | None = None) -> tuple[argparse.Namespace, ArgumentParser]:
    parser = ArgumentParser(prog="python -m momagen.search", description=__doc__.split("\n")[0])
    parser.add_argument("--task")
    parser.add_argument("--level", default="D0")
    parser.add_argument("--num-demos", type=count, default=10)
    parser.add_argument("--max-attempts", type=count, default=None, help="default: 3 x num-demos")
    parser.add_argument("--seed", type=index, default=0, help=f"in [0, {SEED_LIMIT})")
    parser.add_argument("--method", default="momagen")
    parser.add_argument("--backend", default=None,
                        help=f"simulator backend ({', '.join(available_backends())}; default: the config's backend:, "
                             "else pybullet)")
    parser.add_argument("--config", type=Path, default=None, help="YAML of GenerationConfig settings")
    parser.add_argument("--out", type=Path, default=None, help="default outputs/<task>/<level>/<time>")
    parser.add_argument("--resume", action="store_true",
                        help="continue the interrupted run in --out (same settings) instead of refusing the folder")
    parser.add_argument("--rerun", action="store_true", help="write DIR/search.rrd with every search node")
    parser.add_argument("--keep-failed", action="store_true",
                        help="write each failed attempt's longest execution to DIR/failed.hdf5")
    parser.add_argument("--video", action="store_true", help="with --keep-failed: an mp4 per failed attempt in DIR/failed/")
    parser.add_argument("--attempt", type=index, default=None, help="re-run only attempt I of this seed")
    parser.add_argument("--first-attempt", type=index, default=0,
                        help="index of the first attempt (to split one seed's attempts across processes)")
    parser.add_argument("--list-methods", action="store_true", help="print each method's constraints and exit")
    parser.add_argument("--executor", choices=("local", "ray"), default="local",
                        help="where attempts run: local processes (default) or a Ray cluster")
    parser.add_argument("--workers", type=count, default=1,
                        help="attempts run at a time (default 1: in this process); the dataset does not depend on it")
    parser.add_argument("--ray-address", default=None, metavar="auto|HOST:PORT",
                        help="with --executor ray: the cluster to use (default: a private Ray instance here)")
    obs = parser.add_argument_group(
        "observations", "render each kept demo's camera observations into dataset.hdf5 as it is written: the keys "
                        "of python -m momagen.render_obs (obs/<camera>_rgb, _depth, _seg, obs/pointcloud_*, obs_steps)")
    obs.add_argument("--obs", nargs="?", const="rgb,depth,seg", default=None, metavar="LIST",
                     help=f"comma-separated, of {','.join(MODALITIES)} (no LIST: rgb,depth,seg), "
                          "e.g. --obs rgb,depth,seg,pointcloud")
    obs.add_argument("--obs-cameras", nargs="+", default=list(CAMERAS), metavar="CAM",
                     help="robot cameras (default: all three)")
    obs.add_argument("--obs-size", type=count, default=128, metavar="PX", help="image width and height (default 128)")
    obs.add_argument("--obs-every", type=count, default=1, metavar="K", help="render every K-th step (default 1: all)")
    obs.add_argument("--obs-points", type=count, default=4096, metavar="N", help="points per point cloud (default 4096)")
    obs.add_argument("--obs-voxel", type=non_negative_float, default=VOXEL_M, metavar="M",
                     help=f"point-cloud voxel (m) before farthest-point sampling (default {VOXEL_M}; 0: none)")
    return parser.parse_args(argv), parser


@contextmanager
def writing(path: Path) -> Iterator[None]:
    """An OSError while writing ``path`` (full disk, read-only or removed folder) as a user error.

    For an HDF5 file the process then ends at once (exit 2, the error on stderr) without closing
    the file: HDF5 flushes on close, fails again and can crash the interpreter (seen with h5py 3.16
    when writes fail with EFBIG), while the file on disk keeps its last flush, whole demos only, and
    ``stats.json`` the attempts up to that demo (it is written after each attempt)."""
    try:
        yield
    except NoSpaceError as exc:
        raise MomagenError(f"{exc}: free space and continue with --resume") from None
    except OSError as exc:
        message = (f"writing {path} failed ({exc.strerror or exc}); the demos written before are kept: fix the "
                   f"cause and continue with --resume")
        if path.suffix == ".hdf5":
            print(textwrap.fill(f"error: {message}", width=100), file=sys.stderr, flush=True)
            os._exit(EXIT_USER_ERROR)
        raise MomagenError(message) from None


def check_same_run(path: Path, info: DatasetInfo) -> None:
    """A dataset being resumed must have been made with the settings of the resuming command."""
    with h5py.File(path, "r") as f:
        found = read_attrs(f.attrs, path)
    wanted = {k: json.loads(v) if k in JSON_ATTRS else v for k, v in info.attrs().items()}
    for key in RESUME_KEYS:
        if found.get(key) != wanted.get(key):
            raise MomagenError(f"cannot resume {path}: it was generated with another {key} ({found.get(key)!r:.80}, "
                               f"the command gives {wanted.get(key)!r:.80}); resume with the run's own settings")


def next_recording(out: Path) -> Path:
    path, k = out / "search.rrd", 2
    while path.exists():
        path, k = out / f"search.{k}.rrd", k + 1
    return path


def main(argv: list[str] | None = None) -> int:
    args, parser = parse_args(argv)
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
    if args.resume and args.out is None:
        parser.error("--resume needs --out (the folder of the run to continue)")
    if args.ray_address is not None and args.executor != "ray":
        parser.error("--ray-address needs --executor ray")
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
    try:
        backend_config = task.backend_config(**config.backend_overrides())
    except SpecError as exc:
        origin = f"{task.path} (sim:)" + (f" and {args.config}" if args.config else "")
        raise SpecError(origin, exc.field, exc.message) from None
    if not task.source_demo.is_file():
        raise MomagenError(f"task {task.name} has no source demo at {task.source_demo}; record one first")
    max_attempts = args.max_attempts or 3 * args.num_demos
    if args.first_attempt + max_attempts > SEED_LIMIT:
        parser.error(f"--first-attempt + --max-attempts must be at most {SEED_LIMIT} (attempt indices are 32-bit)")
    out = args.out or Path("outputs") / task.name / args.level / datetime.now().strftime("%Y%m%d-%H%M%S")
    check_target(out)
    info = DatasetInfo(task=task.name, robot=task.robot.name, backend=args.backend,
                       renderer=backend_class(args.backend).renderer, backend_config=backend_config.to_dict(),
                       solver=backend_class(args.backend).solver_settings(backend_config),
                       control_hz=backend_config.control_hz,
                       task_path=str(task.path), level=args.level, method=method.name, seed=args.seed,
                       source_demo=str(task.source_demo), config=config.to_dict(), scene=scene_to_dict(task.scene))
    interrupts = Interrupts().install()
    stats = RunStats(task.name, args.level, method.name, args.backend, args.seed, backend_config.grasp_mode,
                     renderer=info.renderer, audit_rate=config.replay_audit)
    first = args.attempt if args.attempt is not None else args.first_attempt
    interrupted = False
    source_demo = load_demo(task.source_demo)  # checked here, before anything is created
    check_source_robot(source_demo, task)
    phases = source.segment_source(source_demo, task)
    with ExitStack() as stack:
        executor = stack.enter_context(closing(make_executor(args, task, method.name, config, source_demo, phases)))
        stack.enter_context(claim(out, "momagen.search", resume=args.resume))
        dataset, failed = out / "dataset.hdf5", out / "failed.hdf5"
        resuming = args.resume and dataset.is_file()
        with writing(dataset):
            if resuming:
                check_same_run(dataset, info)
            writer = stack.enter_context(DemoWriter(dataset, info, mode="a" if resuming else "w"))
            point = resume_point(out / "stats.json", writer.num_demos, first, args.seed) if resuming else None
            if point is not None:
                writer.truncate(point.demos)
                stats.replay_log(point.entries)
                stats.earlier_s = point.earlier_s
                if point.commit is not None:
                    stats.commit = combined_commits([point.commit, stats.commit])
        failed_writer = None
        if args.keep_failed:
            with writing(failed):
                failed_writer = stack.enter_context(DemoWriter(failed, info, mode="a" if resuming and failed.is_file()
                                                               else "w"))
                if point is not None:
                    failed_writer.truncate(_failed_kept(failed_writer, point.next_attempt(first)))
        start = point.next_attempt(first) if point is not None else first
        end = first + (1 if args.attempt is not None else max_attempts)
        if point is not None:
            log.info("resuming %s: %d attempts done (%d demos), continuing at attempt %d", out, stats.attempts,
                     stats.successes, start)
        recorder = None
        if args.rerun:
            from momagen.io.rerun_log import Recorder

            recorder = Recorder(next_recording(out), app_id=f"momagen_{task.name}")
            stack.callback(recorder.close)
        if obs_settings is not None:
            with writing(dataset):
                writer.file["data"].attrs["render_obs"] = obs_settings.record(task.pointcloud_crop)
                writer.file.flush()
        bar = tqdm(total=args.num_demos, initial=min(stats.successes, args.num_demos), unit="demo", dynamic_ncols=True,
                   file=sys.stderr)
        stack.callback(bar.close)
        try:
            outcomes = executor.outcomes(range(start if stats.successes < args.num_demos else end, end))
            stack.callback(outcomes.close)
            for outcome in outcomes:
                interrupts.check()
                with interrupts.deferred():
                    if recorder is not None and outcome.recording is not None:
                        outcome.recording.replay(recorder)  # before the stats mark the attempt finished
                    record(outcome, stats, writer, failed_writer, task, obs_settings, out, args, backend_config)
                if outcome.result.success:
                    bar.update(1)
                bar.set_postfix(attempts=stats.attempts, rate=f"{stats.successes / stats.attempts:.2f}")
                if stats.successes >= args.num_demos:
                    break
            interrupts.check()
        except KeyboardInterrupt:
            interrupts.acknowledge()
            interrupted = True
        finally:
            with writing(out / "stats.json"):
                write_stats(out / "stats.json", stats)
    print(f"{stats.successes}/{stats.attempts} successful demos -> {out / 'dataset.hdf5'}")
    print(f"stats: {out / 'stats.json'}" + (f", recording: {recorder.path} (rerun {recorder.path})"
                                             if recorder is not None else ""))
    if args.keep_failed:
        print(f"failed attempts: {out / 'failed.hdf5'}" + (f", videos in {out / 'failed'}" if args.video else ""))
    if interrupted:
        print(f"interrupted: continue with the same command and --resume --out {out}", file=sys.stderr)
    return 130 if interrupted else 0


def make_executor(args: argparse.Namespace, task: TaskSpec, method: str, config: GenerationConfig,
                  source_demo: Demo, phases: tuple) -> InProcessExecutor | ProcessPoolAttempts:
    """The executor of ``--executor`` and ``--workers`` (see :mod:`momagen.executors`); a Ray cluster
    that cannot be reached is a user error, raised before the output folder is made."""
    if args.executor == "ray":
        from momagen.executors.ray_executor import RayAttempts

        return RayAttempts(RunSpec.of(task, args.level, method, args.backend, args.seed, config, args.keep_failed,
                                      args.rerun), args.workers, args.ray_address)
    if args.workers > 1:
        return ProcessPoolAttempts(RunSpec.of(task, args.level, method, args.backend, args.seed, config,
                                              args.keep_failed, args.rerun), args.workers)
    return InProcessExecutor(AttemptRunner(task, args.level, method, args.backend, args.seed, config,
                                           args.keep_failed, args.rerun, source_demo=source_demo, phases=phases))


def check_source_robot(demo: Demo, task: TaskSpec) -> None:
    """A :class:`MomagenError` when the source demo was recorded on another robot than the task's
    (its ``robot`` attribute or its joints differ): its joint vectors index another robot's joints."""
    robot = str(demo.attrs.get("robot") or task.robot.name)
    if robot != task.robot.name or tuple(demo.joint_names) != tuple(task.robot.joint_names):
        raise MomagenError(
            f"the source demo {demo.path} was recorded on robot '{robot}' ({len(demo.joint_names)} joints), but task "
            f"{task.name} ({task.path}) runs robot '{task.robot.name}' ({len(task.robot.joint_names)} joints); "
            f"generating for another robot than the source demo's is not supported: record a source demo on "
            f"'{task.robot.name}' (tools/record_source_demo.py) or set the task's robot: to '{robot}'")


def record(outcome: AttemptOutcome, stats: RunStats, writer: DemoWriter, failed_writer: DemoWriter | None,
           task: TaskSpec, obs_settings: RenderSettings | None, out: Path, args: argparse.Namespace,
           backend_config: BackendConfig) -> None:
    """Write what attempt ``outcome.index`` produced: its demo, its failed execution, then the stats
    that mark it finished (in that order, see :mod:`momagen.executors.run_stats`)."""
    t0 = time.perf_counter()
    result, i = outcome.result, outcome.index
    if result.success and result.demo is not None:
        demo = result.demo
        with writing(writer.path):
            writer.append(demo, fill=obs_filler(writer, demo, task, obs_settings) if obs_settings is not None else None)
    if failed_writer is not None and not result.success and result.failed_run is not None:
        with writing(failed_writer.path):
            keep_failed(failed_writer, task, i, result, out / "failed" if args.video else None, args.backend,
                        backend_config)
    stats.add(i, result, outcome.extra_s + time.perf_counter() - t0, outcome.visibility_nav if result.success else None,
              outcome.audit)
    with writing(out / "stats.json"):
        write_stats(out / "stats.json", stats)


def _failed_kept(writer: DemoWriter, next_attempt: int) -> int:
    """How many of ``failed.hdf5``'s demos belong to attempts before ``next_attempt`` (they come in order)."""
    data = writer.file["data"]
    return sum(1 for k in data if demo_index(k) is not None and int(data[k].attrs.get("attempt", -1)) < next_attempt)


if __name__ == "__main__":
    run(main)
