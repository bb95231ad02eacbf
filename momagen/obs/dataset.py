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
crop box). With K > 1 the image keys have fewer rows than the low-dimensional ones: robomimic
needs every step (K = 1). Without a modality flag, RGB, depth and segmentation are written; with
only ``--pointcloud N``, only the point cloud. Every frame is its own HDF5 chunk, gzip-compressed
with the shuffle filter.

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
import os
import shutil
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from tqdm import tqdm

from momagen.errors import MomagenError, SpecError
from momagen.io.demos import LIBVER, list_demos, load_demo
from momagen.io.replay import task_for_demo
from momagen.obs.pointcloud import fuse
from momagen.obs.render import StateRenderer, check_cameras, read_states

log = logging.getLogger(__name__)

CAMERAS = ("eyes", "left_wrist", "right_wrist")
FRAMES_PER_JOB = 16
COMPRESSION = {"compression": "gzip", "compression_opts": 4, "shuffle": True}


@dataclass(frozen=True)
class RenderSettings:
    """What is rendered: square images of ``size`` px from ``cameras`` every ``every`` steps, the
    image modalities, and a point cloud of ``points`` points per frame (0: none)."""

    cameras: tuple[str, ...] = CAMERAS
    size: int = 128
    every: int = 1
    rgb: bool = True
    depth: bool = True
    seg: bool = True
    points: int = 0

    def check(self) -> None:
        for name, value, low in (("--size", self.size, 1), ("--every", self.every, 1), ("--pointcloud", self.points, 0)):
            if value < low:
                raise MomagenError(f"{name} must be at least {low}, got {value}")
        if not self.cameras:
            raise MomagenError("--cameras needs at least one camera")
        if len(set(self.cameras)) != len(self.cameras):
            raise MomagenError(f"--cameras names a camera twice: {' '.join(self.cameras)}")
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
    s = job.settings
    rows: dict[str, list[np.ndarray]] = {k: [] for k in s.keys(s.size)}
    for step in job.steps:
        images = renderer.render(step, s.cameras, s.size)
        for cam, img in images.items():
            for key, value in (("rgb", img.rgb), ("depth", img.depth_m), ("seg", img.segmentation)):
                if f"{cam}_{key}" in rows:
                    rows[f"{cam}_{key}"].append(value)
        if s.points:
            cloud = fuse([(images[c], renderer.robot.cameras[c].far) for c in s.cameras], renderer.T_world_base(),
                         crop, s.points)
            rows["pointcloud_xyz"].append(cloud.xyz_base)
            rows["pointcloud_rgb"].append(cloud.rgb)
            rows["pointcloud_seg"].append(cloud.seg)
    return {k: np.stack(v) for k, v in rows.items()}, renderer.segmentation_names()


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
            steps[name] = range(0, int(g["states"].shape[0]), settings.every)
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
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.{os.getpid()}.partial"
    try:
        shutil.copyfile(path, tmp)
        with h5py.File(tmp, "r+", libver=LIBVER) as f:
            _write(f, path, demos, steps, task, settings, workers, progress)
        try:
            os.link(tmp, out)  # unlike a rename, fails instead of replacing a file made meanwhile
        except FileExistsError:
            raise MomagenError(f"{out} appeared while rendering; render_obs never overwrites a file") from None
    finally:
        tmp.unlink(missing_ok=True)
        _renderer.cache_clear()
    return out


def _write(f: h5py.File, path: Path, demos: list[str], steps: dict[str, range], task: str | None,
           settings: RenderSettings, workers: int, progress: bool) -> None:
    keys = settings.keys(settings.size)
    data = f["data"]
    for name in demos:
        g = data[name]
        n = len(steps[name])
        for key, (shape, dtype) in keys.items():
            g.require_group("obs").create_dataset(key, shape=(n, *shape), dtype=dtype, chunks=(1, *shape),
                                                  track_times=False, **COMPRESSION)
        g.create_dataset("obs_steps", data=np.asarray(steps[name], dtype=np.int64), track_times=False)
        g.attrs["obs_every"] = settings.every
    done = {name: 0 for name in demos}
    jobs = list(_jobs(path, demos, steps, task, settings))
    bar = tqdm(total=sum(len(s) for s in steps.values()), unit="frame", desc="render_obs", disable=not progress)
    with bar, _Mapper(workers) as imap:
        for job, (arrays, seg_names) in zip(jobs, imap(_render_job, jobs)):
            name = f"demo_{job.demo_index}"
            if job.steps[0] == steps[name][0]:
                data[name].attrs["seg_names"] = json.dumps({str(k): v for k, v in seg_names.items()})
            start = done[name]
            for key, value in arrays.items():
                data[name]["obs"][key][start:start + len(value)] = value
            done[name] = start + len(job.steps)
            bar.update(len(job.steps))
    data.attrs["render_obs"] = json.dumps({**asdict(settings), "crop_base": _crop_of(path, demos[0], task)})


def _crop_of(path: Path, demo: str, task: str | None) -> list[list[float]]:
    lo, hi = task_for_demo(load_demo(path, int(demo[5:])), task).pointcloud_crop
    return [list(lo), list(hi)]


class _Mapper:
    """``imap`` in this process (1 worker) or over a spawned pool, as a context manager."""

    def __init__(self, workers: int) -> None:
        self.pool = multiprocessing.get_context("spawn").Pool(workers) if workers > 1 else None

    def __enter__(self) -> Callable[..., Iterator[Any]]:
        return self.pool.imap if self.pool is not None else map

    def __exit__(self, *exc: object) -> None:
        if self.pool is not None:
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
    parser.add_argument("--workers", type=int, default=1, help="rendering processes (default 1)")
    parser.add_argument("--task", default=None, help="task name or folder (default: from the file)")
    args = parser.parse_args(argv)
    images = args.rgb or args.depth or args.seg
    default = not images and not args.pointcloud
    settings = RenderSettings(cameras=tuple(args.cameras), size=args.size, every=args.every,
                              rgb=args.rgb or default, depth=args.depth or default, seg=args.seg or default,
                              points=args.pointcloud)
    out = render_dataset(args.dataset, args.out, settings, workers=args.workers, task=args.task)
    print(f"wrote {out}")
    return 0
