"""LeRobotDataset v3.0 export of a dataset: parquet with pyarrow, mp4 with PyAV, field names as in
lerobot's ``datasets/utils.py`` and ``dataset_metadata.py``::

    meta/info.json                 codebase_version "v3.0", fps, features (dtype, shape, names), totals,
                                   chunks_size, data_path / video_path templates, splits {"train": "0:N"}
    meta/stats.json                per feature: min, max, mean, std, count, q01..q99 (images per channel)
    meta/tasks.parquet             task_index, indexed by the task string (pandas index metadata)
    meta/episodes/chunk-000/file-000.parquet
                                   one row per episode: episode_index, tasks, length, data/chunk_index,
                                   data/file_index, dataset_from_index, dataset_to_index,
                                   videos/<key>/{chunk_index, file_index, from_timestamp, to_timestamp},
                                   meta/episodes/{chunk_index, file_index}, stats/<feature>/<stat>
    meta/momagen.json              provenance: source file, episode -> demo and success, keys not exported
    data/chunk-000/file-000.parquet  one row per step of every episode
    videos/observation.images.<camera>/chunk-000/file-000.mp4  all episodes back to back, one per camera

Episode i is ``data/demo_i`` in index order, one frame per recorded step (``fps`` = the control rate).
Features: ``action`` (the recorded actions), ``observation.state`` (``obs/proprio``), one
``observation.<key>`` per other low-dim obs key, ``observation.environment_state`` (the recorded object
poses, when every demo records the same objects), ``next.reward`` and ``next.done`` (the robomimic
convention of :mod:`momagen.export.robomimic`), ``observation.images.<camera>`` videos for every uint8
T x H x W x 3 key ``<camera>_rgb`` (H.264, yuv420p; an odd side is padded by one repeated pixel row or
column, and the feature's shape is the padded one), and lerobot's timestamp, frame_index,
episode_index, index, task_index.
Point clouds are no lerobot feature type: ``obs/pointcloud_*`` keys are float32 features of their fixed
per-frame shape (``observation.pointcloud_xyz`` [N, 3]). Other keys of two or more axes per frame (depth,
segmentation) are exported the same way only up to :data:`MAX_ARRAY_VALUES` values per frame (64 x 64);
larger ones are skipped with a logged note and listed in ``meta/momagen.json`` (a 128 x 128 float depth
image would be 64 KB a frame of uncompressed parquet, and lerobot has no depth video for float maps).

Everything goes into one data file and one video file per camera whatever its size (lerobot's writer
starts new files at 100 MB / 200 MB; its reader takes any file an episode row points to).
"""

from __future__ import annotations

import json
import logging
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from momagen.errors import MomagenError
from momagen.export.dataset import dones_rewards, is_image, num_steps, open_dataset
from momagen.export.mp4 import Mp4Writer, even_shape, video_info
from momagen.export.stats import feature_stats, image_sample_rows, merge_stats, to_json
from momagen.io.demos import read_attrs
from momagen.io.staging import require_new, staged
from momagen.taskspec.task import load_task
from momagen.world.robot import load_robot

log = logging.getLogger(__name__)

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE, DATA_FILES_SIZE_IN_MB, VIDEO_FILES_SIZE_IN_MB = 1000, 100, 200  # lerobot's defaults
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
MAX_ARRAY_VALUES = 64 * 64
ROWS_PER_READ = 256
KNOWN_NAMES = {"base_pose": ["x", "y", "yaw"], "gripper_width": ["left", "right"],
               "left_eef_pose": ["x", "y", "z", "qx", "qy", "qz", "qw"],
               "right_eef_pose": ["x", "y", "z", "qx", "qy", "qz", "qw"]}


@dataclass(frozen=True)
class Column:
    """One per-frame feature: where it comes from in a demo group, and its lerobot dtype and shape."""

    feature: str
    sources: tuple[str, ...]  # datasets of the demo group, concatenated along the last axis
    dtype: str  # "float32", "int64", "bool" or "video"
    shape: tuple[int, ...]
    names: list[str] | None = None

    def entry(self, fps: int) -> dict[str, Any]:
        out: dict[str, Any] = {"dtype": self.dtype, "shape": list(self.shape), "names": self.names}
        if self.dtype == "video":
            out["info"] = video_info(self.shape[0], self.shape[1], fps)  # already even
        return out

    def arrow_type(self) -> pa.DataType:
        t = {"float32": pa.float32(), "int64": pa.int64(), "bool": pa.bool_()}[self.dtype]
        if self.shape == (1,):
            return t
        if len(self.shape) == 1:
            return pa.list_(t, self.shape[0])
        for _ in self.shape:  # datasets' ArrayND storage: nested variable lists
            t = pa.list_(t)
        return t


@dataclass(frozen=True)
class LeRobotSummary:
    path: Path
    episodes: int
    frames: int
    videos: tuple[str, ...]
    skipped: dict[str, str] = field(default_factory=dict)

    def line(self) -> str:
        skipped = f"; not exported: {', '.join(self.skipped)}" if self.skipped else ""
        return (f"wrote {self.path}: LeRobot v3.0, {self.episodes} episodes, {self.frames} frames, "
                f"{len(self.videos)} videos{skipped}")


def export_lerobot(src: str | Path, out_dir: str | Path, task: str | None = None) -> LeRobotSummary:
    """Write dataset ``src`` as a LeRobotDataset v3.0 folder ``out_dir`` (which must not exist).
    ``task`` is the language instruction of every episode (default: the task's ``description``)."""
    src, out_dir = Path(src), require_new(out_dir)
    f, names = open_dataset(src)
    with f, staged(out_dir) as tmp:
        attrs = read_attrs(f.attrs)
        fps = _fps(src, attrs)
        columns, skipped = plan_columns(f["data"], names, str(attrs.get("robot", "")))
        for key, reason in skipped.items():
            log.info("%s: %s not exported: %s", src, key, reason)
        task = task or _task_string(attrs)
        frames = _write(tmp, f["data"], names, columns, fps, task)
        videos = [c.feature for c in columns if c.dtype == "video"]
        features = {c.feature: c.entry(fps) for c in columns} | DEFAULT_FEATURES
        info = {"codebase_version": CODEBASE_VERSION, "robot_type": attrs.get("robot") or None,
                "total_episodes": len(names), "total_frames": frames, "total_tasks": 1, "chunks_size": CHUNKS_SIZE,
                "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB, "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
                "fps": fps, "splits": {"train": f"0:{len(names)}"}, "data_path": DATA_PATH,
                "video_path": VIDEO_PATH if videos else None, "features": features}
        _write_json(tmp / "meta/info.json", info)
        _write_tasks(tmp / "meta/tasks.parquet", [task])
        provenance = {"source": str(src), "task": attrs.get("task"), "level": attrs.get("level"),
                      "method": attrs.get("method"), "skipped": skipped,
                      "episodes": [{"episode_index": i, "demo": n, "success": int(f["data"][n].attrs.get("success", -1))}
                                   for i, n in enumerate(names)]}
        _write_json(tmp / "meta/momagen.json", provenance)
    return LeRobotSummary(out_dir, len(names), frames, tuple(videos), skipped)


DEFAULT_FEATURES = {name: {"dtype": dtype, "shape": [1], "names": None} for name, dtype in (
    ("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"), ("index", "int64"),
    ("task_index", "int64"))}


def plan_columns(data: h5py.Group, names: list[str], robot: str) -> tuple[list[Column], dict[str, str]]:
    """The exported features of the demos ``names`` of ``data``, and the obs keys left out with why."""
    first = data[names[0]]
    action_names, state_names = _robot_names(robot)
    cols = [Column("action", ("actions",), "float32", tuple(first["actions"].shape[1:]), action_names)]
    skipped: dict[str, str] = {}
    joint_names = read_attrs(first.attrs).get("joint_names") or None
    for key, ds in first["obs"].items():
        where = f"obs/{key}"
        if not isinstance(ds, h5py.Dataset):
            continue
        if any(where not in data[n] or data[n][where].shape[1:] != ds.shape[1:]
               or data[n][where].shape[0] != num_steps(data[n]) for n in names):
            skipped[where] = "not in every demo with one row per step and the same per-frame shape"
            continue
        per_frame = tuple(int(s) for s in ds.shape[1:]) or (1,)
        if key == "proprio":
            cols.insert(1, Column("observation.state", (where,), "float32", per_frame,
                                  state_names if state_names and len(state_names) == per_frame[0] else None))
        elif is_image(ds):
            camera = key.removesuffix("_rgb")
            cols.append(Column(f"observation.images.{camera}", (where,), "video",
                               (*even_shape(*per_frame[:2]), 3), ["height", "width", "channels"]))
        elif len(per_frame) == 1 or key.startswith("pointcloud") or int(np.prod(per_frame)) <= MAX_ARRAY_VALUES:
            # vectors and point clouds as float32; a small depth map stays float, a segmentation map integer
            keep_int = len(per_frame) > 1 and not key.startswith("pointcloud") and ds.dtype.kind in "iub"
            dtype = "int64" if keep_int else "float32"
            names_ = KNOWN_NAMES.get(key) or (joint_names if key in ("joint_pos", "joint_vel") else None)
            cols.append(Column(f"observation.{key}", (where,), dtype, per_frame,
                               names_ if names_ and len(per_frame) == 1 and len(names_) == per_frame[0] else None))
        else:
            skipped[where] = (f"{' x '.join(map(str, per_frame))} values per frame, more than {MAX_ARRAY_VALUES}: "
                              "too large for a parquet feature and lerobot has no video type for it")
    objects = [json.loads(data[n].attrs.get("object_names", "[]")) for n in names]
    if objects[0] and all(o == objects[0] for o in objects):
        cols.append(Column("observation.environment_state",
                           tuple(f"datagen_info/object_poses/{o}" for o in objects[0]), "float32",
                           (7 * len(objects[0]),), [f"{o}.{a}" for o in objects[0] for a in KNOWN_NAMES["left_eef_pose"]]))
    elif objects[0]:
        skipped["datagen_info/object_poses"] = "the demos record different objects"
    cols += [Column("next.reward", ("rewards",), "float32", (1,)), Column("next.done", ("dones",), "bool", (1,))]
    return cols, skipped


def _write(root: Path, data: h5py.Group, names: list[str], columns: list[Column], fps: int, task: str) -> int:
    """Data parquet, videos and the episodes parquet and stats.json; returns the number of frames."""
    schema = pa.schema([(c.feature, c.arrow_type()) for c in columns if c.dtype != "video"]
                       + [(k, pa.float32() if k == "timestamp" else pa.int64()) for k in DEFAULT_FEATURES])
    videos = {c.feature: Mp4Writer(root / VIDEO_PATH.format(video_key=c.feature, chunk_index=0, file_index=0), fps,
                                   *data[names[0]][c.sources[0]].shape[1:3]) for c in columns if c.dtype == "video"}
    data_path = root / DATA_PATH.format(chunk_index=0, file_index=0)
    data_path.parent.mkdir(parents=True, exist_ok=True)
    episodes, per_episode_stats, start = [], [], 0
    with pq.ParquetWriter(data_path, schema, compression="snappy") as writer, ExitStack() as open_videos:
        for video in videos.values():
            open_videos.enter_context(video)
        for i, name in enumerate(names):
            group = data[name]
            T = num_steps(group)
            frame_index = np.arange(T)
            table: dict[str, np.ndarray] = {}
            for c in columns:
                if c.dtype == "video":
                    ds = group[c.sources[0]]
                    for s in range(0, T, ROWS_PER_READ):
                        videos[c.feature].add(ds[s:min(s + ROWS_PER_READ, T)])
                else:
                    table[c.feature] = _read(group, c, T)
            table |= {"timestamp": (frame_index / fps).astype(np.float32), "frame_index": frame_index,
                      "episode_index": np.full(T, i), "index": start + frame_index, "task_index": np.zeros(T, int)}
            writer.write_table(pa.table({k: _arrow(v, schema.field(k).type) for k, v in table.items()}, schema=schema))
            stats = {k: feature_stats(v) for k, v in table.items()}
            for c in columns:
                if c.dtype == "video":
                    stats[c.feature] = feature_stats(group[c.sources[0]][image_sample_rows(T)], image=True)
            per_episode_stats.append(stats)
            row: dict[str, Any] = {"episode_index": i, "tasks": [task], "length": T, "data/chunk_index": 0,
                                   "data/file_index": 0, "dataset_from_index": start, "dataset_to_index": start + T}
            for key in videos:
                row |= {f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                        f"videos/{key}/from_timestamp": start / fps, f"videos/{key}/to_timestamp": (start + T) / fps}
            row |= {"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0}
            row |= {f"stats/{k}/{s}": np.asarray(v).tolist() for k, st in stats.items() for s, v in st.items()}
            episodes.append(row)
            start += T
    episodes_path = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    episodes_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(episodes), episodes_path)
    merged = {k: merge_stats([s[k] for s in per_episode_stats]) for k in per_episode_stats[0]}
    _write_json(root / "meta/stats.json", to_json(merged))
    return start


def _read(group: h5py.Group, c: Column, T: int) -> np.ndarray:
    if c.feature in ("next.reward", "next.done"):
        dones, rewards = dones_rewards(group, T)
        return rewards.astype(np.float32) if c.feature == "next.reward" else dones.astype(bool)
    parts = [np.asarray(group[s][()]) for s in c.sources]
    value = np.concatenate(parts, axis=-1) if len(parts) > 1 else parts[0]
    return value.reshape(T, *c.shape).astype({"float32": np.float32, "int64": np.int64}[c.dtype])


def _arrow(values: np.ndarray, pa_type: pa.DataType) -> pa.Array:
    """(T, *shape) -> an arrow column of ``pa_type`` (scalars, fixed-size vectors or nested lists)."""
    if values.ndim == 1 or values.shape[1:] == (1,):
        return pa.array(values.reshape(-1))
    arr: pa.Array = pa.array(values.reshape(-1))
    for size in reversed(values.shape[1:]):
        arr = pa.FixedSizeListArray.from_arrays(arr, size)
    return arr.cast(pa_type)


def _write_tasks(path: Path, tasks: list[str]) -> None:
    """tasks.parquet as pandas writes a frame indexed by ``task`` (lerobot reads it with pandas and looks
    tasks up by that index), without needing pandas here."""
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    meta = {"index_columns": ["task"], "column_indexes": [
        {"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
         "metadata": {"encoding": "UTF-8"}}], "columns": [
        {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
         "metadata": None},
        {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.3"}
    pq.write_table(table.replace_schema_metadata({"pandas": json.dumps(meta)}), path)


def _fps(src: Path, attrs: dict[str, Any]) -> int:
    hz = float(attrs.get("control_hz") or 0.0)
    if hz <= 0 or abs(hz - round(hz)) > 1e-9:
        raise MomagenError(f"{src}: control_hz {hz} is not a whole number of frames per second, which lerobot needs")
    return int(round(hz))


def _task_string(attrs: dict[str, Any]) -> str:
    """The task's one-line ``description`` from its task.yaml, else its name."""
    name = str(attrs.get("task") or "task")
    path = str(attrs.get("task_path") or "")
    try:
        description = load_task(path if path and Path(path).is_file() else name).description
    except MomagenError as exc:
        log.warning("task '%s' not found (%s); its name is the episodes' task string", name, exc)
        return name
    return description or name


def _robot_names(robot: str) -> tuple[list[str] | None, list[str] | None]:
    """Names of the action entries and of ``obs/proprio`` (see :mod:`momagen.io.demos`)."""
    try:
        spec = load_robot(robot)
    except MomagenError as exc:
        log.warning("robot '%s' not found (%s): action and state are exported without names", robot, exc)
        return None, None
    action: list[str] = []
    for group, n in spec.action_layout:
        joints = list(spec.joint_groups[group])
        action += joints if len(joints) == n else [group] if n == 1 else [f"{group}_{k}" for k in range(n)]
    groups = spec.joint_groups
    state = ["base_vx", "base_vy", "base_wz", *groups["torso"], *groups["left_arm"], *groups["right_arm"],
             "left_gripper_width", "right_gripper_width"]
    return action, state


def _write_json(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=4))
