"""Observation rendering from states (``momagen.render_obs``), printed as one JSON object.

    python benchmarks/bench_obs.py [DATASET.hdf5] [--size 128] [--points 4096] [--voxel 0.005] [--every 1] [--frames 20]

On pick_cup's source demo by default (654 steps in the apartment), at the settings users run:

* ``ms_per_frame``: restoring one recorded state and rendering eyes, left_wrist and right_wrist at
  ``size`` x ``size`` with RGB, depth and segmentation (mean over ``--frames`` steps spread over
  the demo, one process);
* ``ms_pointcloud``: fusing those three images in the base frame, cropping, thinning on
  ``--voxel`` (m) voxels and farthest-point sampling to ``--points`` (same frames);
  ``points_cropped`` and ``points_voxels``: the median number of points per frame after the crop
  and after the voxel step, ``frames_fps_on_cropped``: the frames where fewer than ``--points``
  voxels were occupied and the sampling ran on the cropped points (not timed);
* ``frames_per_s``: ``{"1": ..., "2": ...}``, whole ``render_dataset`` runs (images and point
  cloud, every ``--every``-th step, process start-up and writing included) with 1 and 2 workers,
  and ``speedup_2_workers``;
* ``bytes_per_frame``: compressed bytes on disk per rendered frame (three cameras' RGB, depth and
  segmentation plus the point cloud), ``bytes_per_frame_by_key`` per ``obs/`` key (the cameras'
  keys summed over cameras), ``bytes_per_demo``: that times the demo's steps (every step rendered).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import h5py  # noqa: E402
import numpy as np  # noqa: E402

from momagen.io.demos import load_demo  # noqa: E402
from momagen.io.replay import task_for_demo  # noqa: E402
from momagen.obs import VOXEL_M, RenderSettings, StateRenderer, fuse, read_states, render_dataset  # noqa: E402
from momagen.obs.pointcloud import backproject, voxel_representatives  # noqa: E402
from momagen.world.geometry import T_inv  # noqa: E402

SOURCE_DEMO = Path(__file__).resolve().parents[1] / "tasks" / "pick_cup" / "source_demo.hdf5"
CAMERAS = ("eyes", "left_wrist", "right_wrist")


def time_frames(path: Path, size: int, points: int, voxel_m: float, frames: int) -> tuple[float, float, int, dict]:
    """Mean ms per frame of rendering and of the point cloud, the demo's steps, and point counts."""
    demo = load_demo(path, 0)
    task = task_for_demo(demo)
    states = read_states(path, demo.name)
    steps = np.linspace(0, len(states) - 1, frames).round().astype(int)
    render_s = cloud_s = 0.0
    cropped, voxels = [], []
    with StateRenderer(demo, states, task.robot) as renderer:
        first = renderer.render(int(steps[0]), CAMERAS, size)  # first render builds the renderer's caches
        fuse([(first[c], task.robot.cameras[c].far) for c in CAMERAS], renderer.T_world_base(),  # first fuse
             task.pointcloud_crop, points, voxel_m)  # imports open3d and fpsample (about 1 s, once per process)
        for step in steps.tolist():
            t0 = time.perf_counter()
            images = renderer.render(step, CAMERAS, size)
            t1 = time.perf_counter()
            fuse([(images[c], task.robot.cameras[c].far) for c in CAMERAS], renderer.T_world_base(),
                 task.pointcloud_crop, points, voxel_m)
            t2 = time.perf_counter()
            render_s += t1 - t0
            cloud_s += t2 - t1
            n_cropped, n_voxels = count_points(images, renderer.T_world_base(), task, voxel_m)
            cropped.append(n_cropped)
            voxels.append(n_voxels)
    counts = {"points_cropped": int(np.median(cropped)), "points_voxels": int(np.median(voxels)),
              "frames_fps_on_cropped": int(sum(c > points and v < points for c, v in zip(cropped, voxels)))}
    return 1e3 * render_s / frames, 1e3 * cloud_s / frames, len(states), counts


def count_points(images: dict, T_world_base: np.ndarray, task, voxel_m: float) -> tuple[int, int]:
    """Points of a frame inside the crop box, and occupied voxels (= cropped points when ``voxel_m`` is 0)."""
    p_world = np.concatenate([backproject(images[c], task.robot.cameras[c].far)[0] for c in CAMERAS])
    T_base_world = T_inv(T_world_base)
    p_base = p_world @ T_base_world[:3, :3].T + T_base_world[:3, 3]
    lo, hi = (np.asarray(c, float) for c in task.pointcloud_crop)
    p_base = p_base[np.all((p_base >= lo) & (p_base <= hi), axis=1)]
    n_voxels = len(voxel_representatives(p_base, lo, voxel_m)) if voxel_m > 0 and len(p_base) else len(p_base)
    return len(p_base), n_voxels


def storage(path: Path) -> tuple[int, dict[str, int]]:
    """Rendered frames and stored bytes per ``obs/`` key (cameras summed) of a rendered file."""
    by_key: dict[str, int] = {}
    frames = 0
    with h5py.File(path, "r") as f:
        for g in f["data"].values():
            frames += len(g["obs_steps"])
            for key, ds in g["obs"].items():
                kind = key if key.startswith("pointcloud_") else key.rsplit("_", 1)[-1]
                if kind in ("rgb", "depth", "seg") or key.startswith("pointcloud_"):
                    by_key[kind] = by_key.get(kind, 0) + ds.id.get_storage_size()
    return frames, by_key


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("dataset", type=Path, nargs="?", default=SOURCE_DEMO)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--points", type=int, default=4096)
    parser.add_argument("--voxel", type=float, default=VOXEL_M, help="voxel edge (m) before FPS; 0: none")
    parser.add_argument("--every", type=int, default=1,
                        help="steps between frames of the whole-dataset runs (default 1: every step, as a policy reads them)")
    parser.add_argument("--frames", type=int, default=20, help="frames timed for ms_per_frame and ms_pointcloud")
    args = parser.parse_args()
    ms_frame, ms_cloud, steps, counts = time_frames(args.dataset, args.size, args.points, args.voxel, args.frames)
    settings = RenderSettings(cameras=CAMERAS, size=args.size, every=args.every, points=args.points,
                              voxel_m=args.voxel)
    fps: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            out = Path(tmp) / f"rendered_{workers}.hdf5"
            t0 = time.perf_counter()
            render_dataset(args.dataset, out, settings, workers=workers, progress=False)
            elapsed = time.perf_counter() - t0
            frames, by_key = storage(out)
            fps[str(workers)] = frames / elapsed
    per_frame = {k: v / frames for k, v in sorted(by_key.items())}
    bytes_per_frame = sum(per_frame.values())
    print(json.dumps({"dataset": str(args.dataset), "size": args.size, "points": args.points, "voxel_m": args.voxel,
                      "ms_per_frame": round(ms_frame, 2), "ms_pointcloud": round(ms_cloud, 2), **counts,
                      "ms_frame_and_pointcloud": round(ms_frame + ms_cloud, 2),
                      "frames_per_s": {k: round(v, 2) for k, v in fps.items()},
                      "speedup_2_workers": round(fps["2"] / fps["1"], 2),
                      "bytes_per_frame": round(bytes_per_frame), "bytes_per_frame_by_key": {
                          k: round(v) for k, v in per_frame.items()},
                      "demo_steps": steps, "bytes_per_demo": round(bytes_per_frame * steps),
                      "frames_rendered_per_run": frames}))


if __name__ == "__main__":
    main()
