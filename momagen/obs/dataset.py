"""``python -m momagen.render_obs DATASET.hdf5 --out NEW.hdf5``: a dataset's observations rendered from its states.

robomimic's ``dataset_states_to_obs`` for momagen datasets. The input is copied unchanged (every
group and attribute) and each demo ``data/demo_<i>`` gains, for the rendered steps
``obs_steps = 0, K, 2K, ...`` (T' = ceil(T / K) of them, ``--every K``)::

    obs/<camera>_rgb        (T', H, W, 3) uint8
    obs/<camera>_depth      (T', H, W)    float32  m along the optical axis; the camera's far plane
                                                   (eyes 10 m, wrists 3 m) where nothing was hit
    obs/<camera>_seg        (T', H, W)    int32    body ids, see the attribute seg_names; -1 background
    obs/pointcloud_xyz      (T', N, 3)    float32  m in the robot base frame (momagen.obs.pointcloud)
    obs/pointcloud_rgb      (T', N, 3)    uint8
    obs/pointcloud_seg      (T', N)       int32
    obs_steps               (T',)         int64    the step (row of states/actions) of each frame
    attrs: obs_every K, seg_names (JSON {id: body name})

and ``data`` gets the attribute ``render_obs`` (JSON: cameras, size, every, modalities, points,
``voxel_m`` of ``--voxel``, crop box). With K > 1 the image keys have fewer rows than the
low-dimensional ones: robomimic needs every step (K = 1). Without a modality flag, RGB, depth and
segmentation are written; with only ``--pointcloud N``, only the point cloud. Every frame is its
own HDF5 chunk, gzip-compressed with the shuffle filter.

One demo group is rendered by :func:`render_group`, which ``python -m momagen.search --obs ...``
also calls on each demo it keeps, in its own ``dataset.hdf5``.

``--workers N`` splits the frames into runs of :data:`FRAMES_PER_JOB` consecutive steps of one
demo, rendered by N spawned processes (each keeps its current demo's scene loaded); the parent
writes them in order, so the file is byte-identical whatever N. The output is written to a hidden
temporary file beside ``--out`` and linked into place at the end: an interrupted run leaves
nothing at ``--out``, and an existing file is never replaced.
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import multiprocessing
import shutil
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from tqdm import tqdm

from momagen.errors import MomagenError, SpecError, UnknownNameError
from momagen.io.demos import LIBVER, Demo, list_demos, load_demo
from momagen.io.replay import task_for_demo
from momagen.io.staging import staged
from momagen.obs.pointcloud import VOXEL_M, fuse
from momagen.obs.render import RecordedStates, StateRenderer, check_cameras, group_states, read_states
from momagen.taskspec.task import TaskSpec

log = logging.getLogger(__name__)

CAMERAS = ("eyes", "left_wrist", "right_wrist")
MODALITIES = ("rgb", "depth", "seg", "pointcloud")
FRAMES_PER_JOB = 16
COMPRESSION = {"compression": "gzip", "compression_opts": 4, "shuffle": True}
FLAGS = {"cameras": "--cameras", "size": "--size", "every": "--every", "points": "--pointcloud", "voxel_m": "--voxel"}
"""The command-line flag of each :class:`RenderSettings` field, named in errors (render_obs's)."""


@dataclass(frozen=True)
class RenderSettings:
    """What is rendered: square images of ``size`` px from ``cameras`` every ``every`` steps, the
    image modalities, and a point cloud of ``points`` points per frame (0: none), thinned on
    ``voxel_m`` (m) voxels before farthest-point sampling (0: not thinned; see
    :func:`momagen.obs.pointcloud.fuse`)."""

    cameras: tuple[str, ...] = CAMERAS
    size: int = 128
    every: int = 1
    rgb: bool = True
    depth: bool = True
    seg: bool = True
    points: int = 0
    voxel_m: float = VOXEL_M

    @classmethod
    def from_modalities(cls, modalities: str, flags: dict[str, str], **fields: Any) -> RenderSettings:
        """Settings from a comma-separated list of :data:`MODALITIES` (``"rgb,depth,pointcloud"``)
        and the other fields; ``flags`` names the options in errors (see :data:`FLAGS`)."""
        names = [m.strip() for m in modalities.split(",") if m.strip()]
        for name in names:
            if name not in MODALITIES:
                raise UnknownNameError("observation", name, MODALITIES)
        if not names:
            raise MomagenError(f"nothing to render: give {flags['modalities']} one or more of {','.join(MODALITIES)}")
        if "pointcloud" in names and fields.get("points", 1) < 1:
            raise MomagenError(f"{flags['points']} must be at least 1 with pointcloud, got {fields['points']}")
        if "pointcloud" not in names:
            fields["points"] = 0
        settings = cls(rgb="rgb" in names, depth="depth" in names, seg="seg" in names, **fields)
        settings.check(flags)
        return settings

    def check(self, flags: dict[str, str] = FLAGS) -> None:
        """A :class:`MomagenError` naming the option (``flags``) of a value out of range."""
        for name, value, low in (("size", self.size, 1), ("every", self.every, 1), ("points", self.points, 0),
                                 ("voxel_m", self.voxel_m, 0.0)):
            if not value >= low:
                raise MomagenError(f"{flags[name]} must be at least {low}, got {value}")
        if not self.cameras:
            raise MomagenError(f"{flags['cameras']} needs at least one camera")
        if len(set(self.cameras)) != len(self.cameras):
            raise MomagenError(f"{flags['cameras']} names a camera twice: {' '.join(self.cameras)}")
        if not (self.rgb or self.depth or self.seg or self.points):
            raise MomagenError("nothing to render: give --rgb, --depth, --seg or --pointcloud N")

    def keys(self, H: int) -> dict[str, tuple[tuple[int, ...], type]]:
        """Each ``obs/`` key written per frame: its frame shape and dtype."""
        out: dict[str, tuple[tuple[int, ...], type]] = {}
        for cam in self.cameras:
            if self.rgb:
                out[f"{cam}_rgb"] = ((H, H, 3), np.uint8)
            if self.depth:
                out[f"{cam}_depth"] = ((H, H), np.float32)
            if self.seg:
                out[f"{cam}_seg"] = ((H, H), np.int32)
        if self.points:
            out.update(pointcloud_xyz=((self.points, 3), np.float32), pointcloud_rgb=((self.points, 3), np.uint8),
                       pointcloud_seg=((self.points,), np.int32))
        return out

    def steps(self, num_states: int) -> range:
        """The rendered steps of a demo of ``num_states`` recorded states."""
        return range(0, num_states, self.every)

    def record(self, crop_base: tuple) -> str:
        """The ``data`` attribute ``render_obs``: these settings and the crop box, as JSON."""
        return json.dumps({**asdict(self), "crop_base": [list(crop_base[0]), list(crop_base[1])]})


# ------------------------------------------------------------------------------------------ one demo group
def render_frames(renderer: StateRenderer, crop_base: tuple, settings: RenderSettings, steps: Sequence[int]
                  ) -> dict[str, np.ndarray]:
    """The ``obs/`` arrays (one row per step) of ``steps`` of the renderer's demo."""
    s = settings
    rows: dict[str, list[np.ndarray]] = {k: [] for k in s.keys(s.size)}
    for step in steps:
        images = renderer.render(step, s.cameras, s.size)
        for cam, img in images.items():
            for key, value in (("rgb", img.rgb), ("depth", img.depth_m), ("seg", img.segmentation)):
                if f"{cam}_{key}" in rows:
                    rows[f"{cam}_{key}"].append(value)
        if s.points:
            cloud = fuse([(images[c], renderer.robot.cameras[c].far) for c in s.cameras], renderer.T_world_base(),
                         crop_base, s.points, s.voxel_m)
            rows["pointcloud_xyz"].append(cloud.xyz_base)
            rows["pointcloud_rgb"].append(cloud.rgb)
            rows["pointcloud_seg"].append(cloud.seg)
    return {k: np.stack(v) for k, v in rows.items()}


def _add_keys(g: h5py.Group, settings: RenderSettings) -> range:
    """Create the group's empty ``obs/`` keys and its ``obs_steps``; the steps to render."""
    steps = settings.steps(int(g["states"].shape[0]))
    for key, (shape, dtype) in settings.keys(settings.size).items():
        g.require_group("obs").create_dataset(key, shape=(len(steps), *shape), dtype=dtype, chunks=(1, *shape),
                                              track_times=False, **COMPRESSION)
    g.create_dataset("obs_steps", data=np.asarray(steps, dtype=np.int64), track_times=False)
    g.attrs["obs_every"] = settings.every
    return steps


def _write_rows(g: h5py.Group, start: int, arrays: dict[str, np.ndarray], seg_names: dict[int, str]) -> None:
    """Rows ``start``, ``start + 1``, ... of the group's ``obs/`` keys (and ``seg_names`` with the first)."""
    if start == 0:
        g.attrs["seg_names"] = json.dumps({str(k): v for k, v in seg_names.items()})
    for key, value in arrays.items():
        g["obs"][key][start:start + len(value)] = value


def render_group(g: h5py.Group, demo: Demo, task: TaskSpec, settings: RenderSettings,
                 states: RecordedStates | None = None, progress: Callable[[int], None] | None = None) -> None:
    """Add the observations of ``settings`` to the open demo group ``g`` (``data/demo_<i>``),
    rendered in this process in runs of :data:`FRAMES_PER_JOB` frames.

    ``demo`` is that group's demo (its scene, and the file's ``backend`` and ``backend_config`` in
    ``attrs``, as :func:`momagen.io.demos.load_demo` reads them); ``task`` gives the robot and the
    crop box; ``states`` are the group's ``states`` (default: read from ``g``; render_obs reads them
    from its input file instead, because reading them from ``g`` changes where HDF5 places the new
    chunks, and the file would then differ in bytes from one rendered with several workers);
    ``progress`` is called with the number of frames of each run once written."""
    if states is None:
        states = group_states(g, demo.path if demo.path is not None else g.file.filename)
    steps = _add_keys(g, settings)
    with StateRenderer(demo, states, task.robot) as renderer:
        seg_names = renderer.segmentation_names()
        for start in range(0, len(steps), FRAMES_PER_JOB):
            run = steps[start:start + FRAMES_PER_JOB]
            _write_rows(g, start, render_frames(renderer, task.pointcloud_crop, settings, run), seg_names)
            if progress is not None:
                progress(len(run))


@dataclass(frozen=True)
class _Job:
    """Consecutive rendered steps of one demo (what one worker call renders)."""

    path: str
    demo_index: int
    steps: tuple[int, ...]
    task: str | None
    settings: RenderSettings


@functools.lru_cache(maxsize=1)
def _renderer(path: str, demo_index: int, task: str | None) -> tuple[StateRenderer, tuple]:
    """The scene of the demo a process is rendering, kept loaded across its jobs (one at a time)."""
    demo = load_demo(path, demo_index)
    spec = task_for_demo(demo, task)
    return StateRenderer(demo, read_states(path, demo.name), spec.robot), spec.pointcloud_crop


def _render_job(job: _Job) -> tuple[dict[str, np.ndarray], dict[int, str]]:
    """The ``obs/`` arrays (one row per step) of ``job`` and the segmentation ids of its scene."""
    renderer, crop = _renderer(job.path, job.demo_index, job.task)
    return render_frames(renderer, crop, job.settings, job.steps), renderer.segmentation_names()


def _jobs(path: Path, demos: list[str], steps: dict[str, range], task: str | None, settings: RenderSettings
          ) -> Iterator[_Job]:
    for name in demos:
        todo = steps[name]
        for start in range(0, len(todo), FRAMES_PER_JOB):
            yield _Job(str(path), int(name[5:]), tuple(todo[start:start + FRAMES_PER_JOB]), task, settings)


def _check_input(path: Path, settings: RenderSettings, task: str | None) -> tuple[list[str], dict[str, range]]:
    """The demos and the steps to render of each; every user error before anything is written."""
    demos = list_demos(path)
    if not demos:
        raise SpecError(path, "data", "holds no demos")
    first = load_demo(path, int(demos[0][5:]))
    check_cameras(task_for_demo(first, task).robot, settings.cameras)
    keys = settings.keys(settings.size)
    steps = {}
    with h5py.File(path, "r") as f:
        for name in demos:
            g = f["data"][name]
            if "states" not in g:
                raise SpecError(path, f"data/{name}/states", "is missing: observations are rendered from the recorded "
                                                             "states, so this dataset cannot be rendered")
            clash = [k for k in keys if f"obs/{k}" in g] + (["obs_steps"] if "obs_steps" in g else [])
            if clash:
                raise SpecError(path, f"data/{name}/obs/{clash[0]}", "exists already: this dataset was rendered "
                                                                      "before; render from the original dataset")
            steps[name] = settings.steps(int(g["states"].shape[0]))
    return demos, steps


def render_dataset(path: str | Path, out: str | Path, settings: RenderSettings, workers: int = 1,
                   task: str | None = None, progress: bool = True) -> Path:
    """Copy ``path`` to ``out`` with the rendered observations added (see the module docstring)."""
    path, out = Path(path), Path(out)
    settings.check()
    if workers < 1:
        raise MomagenError(f"--workers must be at least 1, got {workers}")
    if out.exists():
        raise MomagenError(f"{out} exists already; render_obs never overwrites a file: choose another --out")
    demos, steps = _check_input(path, settings, task)
    try:
        with staged(out) as tmp:
            shutil.copyfile(path, tmp)
            with h5py.File(tmp, "r+", libver=LIBVER) as f:
                _write(f, path, demos, steps, task, settings, workers, progress)
    finally:
        _renderer.cache_clear()
    return out


def _write(f: h5py.File, path: Path, demos: list[str], steps: dict[str, range], task: str | None,
           settings: RenderSettings, workers: int, progress: bool) -> None:
    """Every demo's observations into ``f`` (the copy of ``path``). The HDF5 calls are the same, in
    the same order, with one worker (:func:`render_group` per demo) and with several (their jobs'
    rows written as they come back, in order), so the two files are byte-identical."""
    data = f["data"]
    bar = tqdm(total=sum(len(s) for s in steps.values()), unit="frame", desc="render_obs", disable=not progress)
    with bar:
        if workers == 1:
            for name in demos:
                demo = load_demo(path, int(name[5:]))
                render_group(data[name], demo, task_for_demo(demo, task), settings, read_states(path, name),
                             progress=bar.update)
        else:
            jobs = list(_jobs(path, demos, steps, task, settings))
            with _Mapper(workers) as imap:
                for job, (arrays, seg_names) in zip(jobs, imap(_render_job, jobs)):
                    g = data[f"demo_{job.demo_index}"]
                    start = steps[g.name.rsplit("/", 1)[1]].index(job.steps[0])
                    if start == 0:
                        _add_keys(g, settings)
                    _write_rows(g, start, arrays, seg_names)
                    bar.update(len(job.steps))
    data.attrs["render_obs"] = settings.record(_crop_of(path, demos[0], task))


def _crop_of(path: Path, demo: str, task: str | None) -> tuple:
    return task_for_demo(load_demo(path, int(demo[5:])), task).pointcloud_crop


class _Mapper:
    """``imap`` over a pool of ``workers`` spawned processes, as a context manager."""

    def __init__(self, workers: int) -> None:
        self.pool = multiprocessing.get_context("spawn").Pool(workers)

    def __enter__(self) -> Callable[..., Iterator[Any]]:
        return self.pool.imap

    def __exit__(self, *exc: object) -> None:
        self.pool.terminate()
        self.pool.join()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m momagen.render_obs",
                                     description="Render camera observations and point clouds of a dataset from its "
                                                 "recorded states into a new file.")
    parser.add_argument("dataset", type=Path, help="a momagen dataset (HDF5, robomimic layout) with states")
    parser.add_argument("--out", type=Path, required=True, help="the new file (must not exist)")
    parser.add_argument("--cameras", nargs="+", default=list(CAMERAS), help="robot cameras (default: all three)")
    parser.add_argument("--size", type=int, default=128, help="image width and height in px (default 128)")
    parser.add_argument("--every", type=int, default=1, help="render every K-th step (default 1: all)")
    parser.add_argument("--rgb", action="store_true", help="store <camera>_rgb")
    parser.add_argument("--depth", action="store_true", help="store <camera>_depth (m)")
    parser.add_argument("--seg", action="store_true", help="store <camera>_seg (body ids)")
    parser.add_argument("--pointcloud", type=int, default=0, metavar="N",
                        help="store a fused point cloud of N points per frame (e.g. 4096)")
    parser.add_argument("--voxel", type=float, default=VOXEL_M, metavar="M",
                        help=f"point cloud: keep one point per M-metre voxel before farthest-point sampling "
                             f"(default {VOXEL_M}; 0: sample from every cropped point, slower)")
    parser.add_argument("--workers", type=int, default=1, help="rendering processes (default 1)")
    parser.add_argument("--task", default=None, help="task name or folder (default: from the file)")
    args = parser.parse_args(argv)
    images = args.rgb or args.depth or args.seg
    default = not images and not args.pointcloud
    settings = RenderSettings(cameras=tuple(args.cameras), size=args.size, every=args.every,
                              rgb=args.rgb or default, depth=args.depth or default, seg=args.seg or default,
                              points=args.pointcloud, voxel_m=args.voxel)
    out = render_dataset(args.dataset, args.out, settings, workers=args.workers, task=args.task)
    print(f"wrote {out}")
    return 0
