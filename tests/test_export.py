"""Exports: robomimic-complete datasets (next_obs, dones, rewards, masks) and the LeRobot v3.0 layout read
back with pyarrow, json and PyAV, on pick_cup's source demo cut into three demos with synthetic cameras."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import av
import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest

from momagen.cli import run
from momagen.export import complete_for_robomimic, export_lerobot, split_demos
from momagen.export.__main__ import main
from momagen.io.demos import DatasetInfo, Demo, DemoWriter, Frames, load_demo
from momagen.taskspec.task import load_task

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ROOT / "tasks/pick_cup/source_demo.hdf5"
with h5py.File(SOURCE) as _f:
    N = int(_f["data/demo_0"].attrs["num_samples"])  # read here: the source demo is re-recorded now and then
CUTS = (0, N * 3 // 10, N * 7 // 10, N)  # three demos of 30 %, 40 % and 30 % of the source
CAMERAS = {"eyes_rgb": (32, 32), "left_wrist_rgb": (16, 24), "right_wrist_rgb": (15, 17)}  # odd sides are padded


def _rows(frames: Frames, a: int, b: int) -> Frames:
    return Frames(q=frames.q[a:b], qd=frames.qd[a:b], base_pose=frames.base_pose[a:b], eef_pose=frames.eef_pose[a:b],
                  gripper_width=frames.gripper_width[a:b], held=frames.held[a:b],
                  object_poses={n: p[a:b] for n, p in frames.object_poses.items()}, proprio=frames.proprio[a:b])


def brightness(episode: int, t: np.ndarray) -> np.ndarray:
    """The grey level of frame t of an episode in the synthetic videos: tells episodes and frames apart."""
    return 20 + 70 * episode + 4 * (np.asarray(t) % 10)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    src = load_demo(SOURCE)
    a = src.attrs
    info = DatasetInfo(task=a["task"], robot=a["robot"], backend=a["backend"], backend_config=a["backend_config"],
                       control_hz=a["control_hz"], task_path=a["task_path"], level="D1", method="momagen")
    path = tmp_path_factory.mktemp("export") / "pick_cup_d1.hdf5"
    with DemoWriter(path, info) as writer:
        for i, (lo, hi) in enumerate(zip(CUTS[:-1], CUTS[1:], strict=True)):
            final = _rows(src.obs, hi, hi + 1) if hi < src.num_steps else src.final
            writer.append(Demo(actions=src.actions[lo:hi], obs=_rows(src.obs, lo, hi), final=final, scene=src.scene,
                               joint_names=src.joint_names, success=(i != 1)))
    rng = np.random.default_rng(0)
    with h5py.File(path, "a") as f:
        for i in range(len(CUTS) - 1):
            obs, T = f[f"data/demo_{i}/obs"], CUTS[i + 1] - CUTS[i]
            level = brightness(i, np.arange(T)).astype(np.uint8)
            for key, (h, w) in CAMERAS.items():
                obs.create_dataset(key, data=np.broadcast_to(level[:, None, None, None], (T, h, w, 3)),
                                   chunks=(1, h, w, 3), compression="gzip")
            obs["eyes_depth"] = rng.uniform(0.2, 3.0, size=(T, 16, 16)).astype(np.float32)
            obs["right_wrist_depth"] = np.ones((T, 72, 72), np.float32)  # 5184 values a frame: too large
            obs["pointcloud_xyz"] = rng.normal(size=(T, 32, 3)).astype(np.float32)
            obs["pointcloud_rgb"] = rng.integers(0, 256, size=(T, 32, 3), dtype=np.uint8)
    return path


@pytest.fixture(scope="module")
def lerobot(dataset: Path) -> Path:
    out = dataset.parent / "lerobot"
    export_lerobot(dataset, out)
    return out


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ------------------------------------------------------------------ robomimic

def test_next_obs_is_obs_shifted_with_the_state_after_the_last_action(dataset: Path, tmp_path: Path):
    before = _sha(dataset)
    summary = complete_for_robomimic(dataset, tmp_path / "rm.hdf5")
    assert _sha(dataset) == before, "the input must not change"
    assert summary.repeated_last == tuple(sorted([*CAMERAS, "eyes_depth", "right_wrist_depth", "pointcloud_xyz",
                                                  "pointcloud_rgb"]))
    with h5py.File(dataset) as src, h5py.File(tmp_path / "rm.hdf5") as f:
        for name in ("demo_0", "demo_1", "demo_2"):
            g = f["data"][name]
            assert set(g["next_obs"]) == set(g["obs"])
            for key in g["obs"]:
                obs, nxt = g["obs"][key][()], g["next_obs"][key][()]
                np.testing.assert_array_equal(nxt[:-1], obs[1:])
                if f"final/obs/{key}" in g:
                    np.testing.assert_array_equal(nxt[-1], g["final/obs"][key][0])
                    assert g["next_obs"][key].attrs["last_row"] == "final"
                else:
                    np.testing.assert_array_equal(nxt[-1], obs[-1])
                    assert g["next_obs"][key].attrs["last_row"] == "repeated"
            T = g.attrs["num_samples"]
            np.testing.assert_array_equal(g["dones"][()], np.eye(T)[-1])
            success = g.attrs["success"] == 1
            np.testing.assert_array_equal(g["rewards"][()], np.eye(T)[-1] * success)
        # every group and attribute of the input is still there
        src_items: list[str] = []
        src.visit(src_items.append)
        assert all(item in f for item in src_items)
        assert dict(f["data"].attrs) == dict(src["data"].attrs) and dict(f.attrs) == dict(src.attrs)
        assert g["next_obs/eyes_rgb"].compression == "gzip", "next_obs is stored like obs"


def test_masks_partition_the_demos_and_the_split_is_seeded(dataset: Path, tmp_path: Path):
    complete_for_robomimic(dataset, tmp_path / "a.hdf5", valid_fraction=0.5, split_seed=3)
    complete_for_robomimic(dataset, tmp_path / "b.hdf5", valid_fraction=0.5, split_seed=3)
    masks = []
    for name in ("a.hdf5", "b.hdf5"):
        with h5py.File(tmp_path / name) as f:
            assert f["mask/train"].dtype.kind == "S"
            train = [n.decode() for n in f["mask/train"][()]]
            valid = [n.decode() for n in f["mask/valid"][()]]
        masks.append((train, valid))
        assert sorted(train + valid) == ["demo_0", "demo_1", "demo_2"] and len(valid) == 1  # floor(0.5 * 3)
    assert masks[0] == masks[1]
    names = [f"demo_{i}" for i in range(10)]
    train, valid = split_demos(names)
    assert len(valid) == 1 and sorted(train + valid, key=lambda n: int(n[5:])) == names
    assert {tuple(split_demos(names, 0.3, seed)[1]) for seed in range(5)} != {tuple(split_demos(names, 0.3, 0)[1])}
    assert split_demos(["demo_0"], 0.9) == (["demo_0"], []), "at least one demo trains"


def test_robomimic_style_reading(dataset: Path, tmp_path: Path):
    """What robomimic's SequenceDataset does: demos from a filter key, then obs / next_obs / actions by name."""
    out = tmp_path / "rm.hdf5"
    complete_for_robomimic(dataset, out, valid_fraction=0.34)
    with h5py.File(out) as f:
        env_meta = json.loads(f["data"].attrs["env_args"])
        assert env_meta["env_name"] == "pick_cup"
        for split in ("train", "valid"):
            demos = sorted(e.decode("utf-8") for e in np.array(f[f"mask/{split}"]))
            assert demos
            for ep in demos:
                T = int(f[f"data/{ep}"].attrs["num_samples"])
                for k in ("joint_pos", "proprio", "eyes_rgb"):
                    assert f[f"data/{ep}/obs/{k}"].shape[0] == f[f"data/{ep}/next_obs/{k}"].shape[0] == T
                assert f[f"data/{ep}/actions"].shape == (T, 21)
                assert f[f"data/{ep}/rewards"].shape == f[f"data/{ep}/dones"].shape == (T,)


# ------------------------------------------------------------------ LeRobot

def test_lerobot_schema(lerobot: Path):
    info = json.loads((lerobot / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30 and info["robot_type"] == "r1"
    assert info["total_episodes"] == 3 and info["total_frames"] == N and info["total_tasks"] == 1
    assert info["splits"] == {"train": "0:3"} and info["chunks_size"] == 1000
    features = info["features"]
    videos = {k for k, v in features.items() if v["dtype"] == "video"}
    assert videos == {"observation.images.eyes", "observation.images.left_wrist", "observation.images.right_wrist"}
    assert features["observation.images.right_wrist"]["shape"] == [16, 18, 3]
    assert features["observation.images.eyes"]["info"]["video.codec"] == "h264"
    assert features["observation.pointcloud_xyz"] == {"dtype": "float32", "shape": [32, 3], "names": None}
    assert features["observation.eyes_depth"]["shape"] == [16, 16]
    assert "observation.right_wrist_depth" not in features
    assert "obs/right_wrist_depth" in json.loads((lerobot / "meta/momagen.json").read_text())["skipped"]
    assert features["action"]["shape"] == [21] and len(features["action"]["names"]) == 21
    assert features["observation.state"]["shape"] == [21]
    assert features["observation.environment_state"]["shape"] == [7]  # the cup's pose
    assert info["data_path"].format(chunk_index=0, file_index=0) == "data/chunk-000/file-000.parquet"
    table = pq.read_table(lerobot / "data/chunk-000/file-000.parquet")
    assert set(table.column_names) == set(features) - videos
    row = table.slice(0, 1).to_pylist()[0]
    for name in table.column_names:
        shape = features[name]["shape"]
        assert np.asarray(row[name]).shape == (() if shape == [1] else tuple(shape)), name


def test_lerobot_frames_timestamps_and_episode_ranges(dataset: Path, lerobot: Path):
    data = pq.read_table(lerobot / "data/chunk-000/file-000.parquet").to_pydict()
    episodes = pq.read_table(lerobot / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    np.testing.assert_array_equal(data["index"], np.arange(N))
    lengths = np.diff(CUTS)
    assert [e["length"] for e in episodes] == lengths.tolist()
    src = load_demo(SOURCE)
    for e, ep in enumerate(episodes):
        lo, hi = ep["dataset_from_index"], ep["dataset_to_index"]
        assert (lo, hi) == (CUTS[e], CUTS[e + 1]) and ep["episode_index"] == e
        assert ep["tasks"] == [load_task("pick_cup").description]
        np.testing.assert_array_equal(data["episode_index"][lo:hi], np.full(hi - lo, e))
        frame_index = np.asarray(data["frame_index"][lo:hi])
        np.testing.assert_array_equal(frame_index, np.arange(hi - lo))
        np.testing.assert_allclose(data["timestamp"][lo:hi], frame_index / 30.0, atol=1e-5)
        np.testing.assert_allclose(np.asarray(data["action"][lo:hi]), src.actions[lo:hi], atol=1e-5)
        done = np.asarray(data["next.done"][lo:hi])
        assert done[-1] and not done[:-1].any()
        assert np.asarray(data["next.reward"][lo:hi]).sum() == (e != 1)
        for cam in ("eyes", "left_wrist", "right_wrist"):
            key = f"videos/observation.images.{cam}"
            assert ep[f"{key}/from_timestamp"] == pytest.approx(lo / 30.0)
            assert ep[f"{key}/to_timestamp"] == pytest.approx(hi / 30.0)
    tasks = pq.read_table(lerobot / "meta/tasks.parquet")
    assert tasks.to_pydict() == {"task_index": [0], "task": [load_task("pick_cup").description]}
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]


def test_lerobot_videos_hold_every_frame_at_its_timestamp(lerobot: Path):
    episodes = pq.read_table(lerobot / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    for cam in ("eyes", "left_wrist", "right_wrist"):
        with av.open(str(lerobot / f"videos/observation.images.{cam}/chunk-000/file-000.mp4")) as c:
            stream = c.streams.video[0]
            decoded = [(float(fr.pts * stream.time_base), fr.to_ndarray(format="rgb24").mean()) for fr in c.decode(stream)]
        times, levels = np.array(decoded).T
        assert len(times) == N, cam
        np.testing.assert_allclose(times, np.arange(N) / 30.0, atol=1e-4)
        for e, ep in enumerate(episodes):
            k = round(ep[f"videos/observation.images.{cam}/from_timestamp"] * 30)
            n = ep["length"]
            np.testing.assert_allclose(levels[k:k + n], brightness(e, np.arange(n)), atol=4)


def test_lerobot_stats(dataset: Path, lerobot: Path):
    stats = json.loads((lerobot / "meta/stats.json").read_text())
    info = json.loads((lerobot / "meta/info.json").read_text())
    assert set(stats) == set(info["features"])
    src = load_demo(SOURCE)
    np.testing.assert_allclose(stats["action"]["mean"], src.actions.mean(axis=0), atol=1e-5)
    np.testing.assert_allclose(stats["action"]["std"], src.actions.std(axis=0), atol=1e-5)
    np.testing.assert_allclose(stats["action"]["min"], src.actions.min(axis=0), atol=1e-6)
    assert stats["action"]["count"] == [N]
    eyes = {k: np.asarray(v) for k, v in stats["observation.images.eyes"].items()}
    assert eyes["mean"].shape == (3, 1, 1) and 0.0 <= eyes["min"].min() <= eyes["max"].max() <= 1.0
    assert np.asarray(stats["observation.pointcloud_xyz"]["mean"]).shape == (3,)
    assert stats["index"]["max"] == [N - 1] and stats["timestamp"]["min"] == [0.0]
    episodes = pq.read_table(lerobot / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert episodes[1]["stats/action/count"] == [CUTS[2] - CUTS[1]]


# ------------------------------------------------------------------ the command and its errors

def _fails(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    with pytest.raises(SystemExit) as exc:
        run(lambda: main(list(argv)))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err
    return " ".join(err.split())  # momagen.cli.run wraps the one paragraph at 100 columns


def test_bad_input_is_one_clear_line(dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    assert "does not exist" in _fails(capsys, str(tmp_path / "nope.hdf5"), "--format", "robomimic",
                                      "--out", str(tmp_path / "x.hdf5"))
    existing = tmp_path / "taken"
    existing.mkdir()
    (existing / "keep.txt").write_text("mine")
    for fmt in ("lerobot", "robomimic"):
        assert "already exists" in _fails(capsys, str(dataset), "--format", fmt, "--out", str(existing))
    assert (existing / "keep.txt").read_text() == "mine" and len(list(existing.iterdir())) == 1
    empty = tmp_path / "empty.hdf5"
    with h5py.File(empty, "w") as f:
        f.create_group("data")
    assert "no demos" in _fails(capsys, str(empty), "--format", "lerobot", "--out", str(tmp_path / "e"))
    assert not (tmp_path / "e").exists() and not list(tmp_path.glob(".e.partial*"))


def test_unknown_format_through_python_m(dataset: Path, tmp_path: Path):
    proc = subprocess.run([sys.executable, "-m", "momagen.export", str(dataset), "--format", "zarr",
                           "--out", str(tmp_path / "z")], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2
    assert "unknown export format 'zarr'; valid export formats are: lerobot, robomimic" in proc.stderr
    assert not (tmp_path / "z").exists()
