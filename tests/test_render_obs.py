"""Observation rendering from states (momagen.obs, ``python -m momagen.render_obs``) on pick_cup's source demo,
and while generating (``python -m momagen.search --obs``).

Small images (32-64 px) and few frames (``--every``) keep the file fast; the geometry check uses
the demo's recorded cup pose and the cup's primitives from its scene description."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from momagen.cli import run
from momagen.errors import SpecError
from momagen.io.demos import T_from_pose7, load_demo
from momagen.io.replay import scene_for_demo, task_for_demo
from momagen.obs import VOXEL_M, RenderSettings, StateRenderer, fuse, read_states, render_dataset, voxel_representatives
from momagen.obs import dataset as obs_dataset
from momagen.obs.dataset import main
from momagen.obs.pointcloud import farthest_points
from momagen.taskspec.task import DEFAULT_POINTCLOUD_CROP, load_task
from momagen.world.bodies import Shape

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ROOT / "tasks" / "pick_cup" / "source_demo.hdf5"
CAMERAS = ("eyes", "left_wrist", "right_wrist")
EVERY = 80  # 9 of the demo's 654 steps
SIZE = 64
POINTS = 512


def render(out: Path, *flags: str) -> tuple[int, str]:
    """Run the command in this process as the CLI does; (exit code, stderr text)."""
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as exit_info:
        run(lambda: main([str(a) for a in flags] + ["--out", str(out)]))
    return int(exit_info.value.code), " ".join(err.getvalue().split())  # the CLI wraps its paragraph


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("obs") / "rendered.hdf5"
    render_dataset(SOURCE, out, RenderSettings(size=SIZE, every=EVERY, points=POINTS), progress=False)
    return out


# ------------------------------------------------------------------------------------------ geometry
def _sdf(shape: Shape, p_shape: np.ndarray) -> np.ndarray:
    """Signed distance (m) of points in a box's or z-cylinder's own frame to its surface."""
    if shape.kind == "box":
        q = np.abs(p_shape) - np.asarray(shape.size) / 2.0
    else:
        r, length = shape.size
        q = np.column_stack([np.linalg.norm(p_shape[:, :2], axis=1) - r, np.abs(p_shape[:, 2]) - length / 2.0])
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def test_points_labelled_cup_lie_on_the_cup_surface(rendered: Path, kin) -> None:
    demo = load_demo(rendered)
    cup = next(b for b in scene_for_demo(demo).bodies if b.name == "cup")
    states = read_states(rendered, "demo_0")
    checked = 0
    with h5py.File(rendered) as f:
        g = f["data/demo_0"]
        names = {v: int(k) for k, v in json.loads(g.attrs["seg_names"]).items()}
        for i, step in enumerate(g["obs_steps"][()].tolist()):
            xyz_base = g["obs/pointcloud_xyz"][i].astype(float)
            on_cup = g["obs/pointcloud_seg"][i] == names["cup"]
            if on_cup.sum() < 3:
                continue
            T_world_base = kin.fk(states.q[step], kin.spec.base_link)
            T_cup_world = np.linalg.inv(T_from_pose7(states.object_poses["cup"][step]))
            T_cup_base = T_cup_world @ T_world_base
            p_cup = xyz_base[on_cup] @ T_cup_base[:3, :3].T + T_cup_base[:3, 3]
            dist = np.min([_sdf(s, p_cup @ np.linalg.inv(s.T_body_shape)[:3, :3].T
                                + np.linalg.inv(s.T_body_shape)[:3, 3]) for s in cup.shapes], axis=0)
            assert np.abs(dist).max() < 3e-3, f"step {step}: a cup point is {1e3 * np.abs(dist).max():.1f} mm off"
            checked += 1
    assert checked >= 5, f"the cup was seen in only {checked} rendered frames"


def _camera_images(step: int, size: int):
    """pick_cup's task, its source demo's camera images at ``step`` (with each camera's far plane) and
    the base pose there."""
    demo = load_demo(SOURCE)
    task = task_for_demo(demo)
    with StateRenderer(demo, read_states(SOURCE, demo.name), task.robot) as renderer:
        images = [(img, task.robot.cameras[c].far) for c, img in renderer.render(step, CAMERAS, size).items()]
        return task, images, renderer.T_world_base()


def test_point_cloud_respects_the_crop_box_and_pads_by_repeating() -> None:
    task, images, T_world_base = _camera_images(460, 32)
    lo, hi = np.array([0.3, -0.5, 0.6]), np.array([1.2, 0.5, 1.0])  # around the table top ahead
    cloud = fuse(images, T_world_base, (lo, hi), 200)
    assert cloud.xyz_base.shape == (200, 3) and cloud.xyz_base.dtype == np.float32
    assert np.all(cloud.xyz_base >= lo - 1e-6) and np.all(cloud.xyz_base <= hi + 1e-6)
    assert len(np.unique(cloud.xyz_base, axis=0)) == 200  # FPS picks distinct points
    tiny = fuse(images, T_world_base, (np.array([0.3, -0.05, 0.6]), np.array([0.6, 0.05, 0.9])), 5000)
    distinct = np.unique(tiny.xyz_base, axis=0)
    assert 0 < len(distinct) < 5000, "expected fewer points in the small box than asked for"
    m = len(distinct)
    np.testing.assert_array_equal(tiny.xyz_base[m:2 * m], tiny.xyz_base[:m])  # repeated in order
    empty = fuse(images, T_world_base, (np.array([10.0, 10.0, 10.0]), np.array([11.0, 11.0, 11.0])), 8)
    assert np.all(empty.seg == -1) and np.all(empty.xyz_base == 0)


def test_voxel_representatives_keep_the_first_point_of_each_voxel() -> None:
    p = np.array([[0.012, 0.0, 0.0], [0.001, 0.001, 0.0], [0.004, 0.004, 0.004], [0.011, 0.003, 0.0],
                  [0.0, 0.0, 0.006], [0.002, 0.0, 0.0]])
    # 5 mm voxels from the origin: {1, 2, 5} share (0, 0, 0), {0, 3} share (2, 0, 0), 4 is (0, 0, 1)
    np.testing.assert_array_equal(voxel_representatives(p, np.zeros(3), 0.005), [0, 1, 4])
    np.testing.assert_array_equal(voxel_representatives(p[::-1], np.zeros(3), 0.005), [0, 1, 2])


def test_voxel_thinning_then_fps_and_its_fallback() -> None:
    task, images, T_world_base = _camera_images(460, 64)
    crop = task.pointcloud_crop
    every_point = fuse(images, T_world_base, crop, 400, voxel_m=0.0)
    thinned = fuse(images, T_world_base, crop, 400)  # VOXEL_M
    assert thinned.xyz_base.shape == (400, 3) and len(np.unique(thinned.xyz_base, axis=0)) == 400
    assert not np.array_equal(thinned.xyz_base, every_point.xyz_base)
    # every thinned point is one of the back-projected pixels, with that pixel's colour and label
    pixels = fuse(images, T_world_base, crop, 100_000, voxel_m=0.0)  # all cropped points (repeated)
    index = {tuple(p): i for i, p in enumerate(pixels.xyz_base.tolist())}
    rows = [index[tuple(p)] for p in thinned.xyz_base.tolist()]
    np.testing.assert_array_equal(pixels.rgb[rows], thinned.rgb)
    np.testing.assert_array_equal(pixels.seg[rows], thinned.seg)
    # fewer occupied voxels than points asked for: sampled from every cropped point instead
    coarse = fuse(images, T_world_base, crop, 400, voxel_m=0.5)
    np.testing.assert_array_equal(coarse.xyz_base, every_point.xyz_base)
    np.testing.assert_array_equal(coarse.seg, every_point.seg)


# ------------------------------------------------------------------------------------------ the file
def test_farthest_point_sampling_is_exact() -> None:
    # Each pick is a point farthest from the picks before it: an approximate sampler fails this.
    task, images, T_world_base = _camera_images(460, 64)
    cloud = fuse(images, T_world_base, task.pointcloud_crop, 100_000, voxel_m=0.0)
    points = np.unique(cloud.xyz_base, axis=0).astype(np.float64)  # every cropped pixel once
    picks = farthest_points(points, 500)
    assert len(set(picks.tolist())) == 500
    nearest = np.full(len(points), np.inf)
    for before, pick in zip(picks[:-1], picks[1:]):
        nearest = np.minimum(nearest, np.linalg.norm(points - points[before], axis=1))
        assert nearest[pick] >= nearest.max() - 1e-6


def test_keys_shapes_and_dtypes(rendered: Path) -> None:
    with h5py.File(SOURCE) as src, h5py.File(rendered) as f:
        src.visit(lambda k: f[k])  # every original group and dataset is still there
        assert dict(src.attrs) == dict(f.attrs)
        g = f["data/demo_0"]
        T = len(range(0, g["states"].shape[0], EVERY))
        for cam in CAMERAS:
            rgb, depth, seg = g[f"obs/{cam}_rgb"], g[f"obs/{cam}_depth"], g[f"obs/{cam}_seg"]
            assert (rgb.shape, rgb.dtype) == ((T, SIZE, SIZE, 3), np.uint8)
            assert (depth.shape, depth.dtype) == ((T, SIZE, SIZE), np.float32)
            assert (seg.shape, seg.dtype) == ((T, SIZE, SIZE), np.int32)
            assert rgb.chunks == (1, SIZE, SIZE, 3) and rgb.compression == "gzip"
            far = load_task("pick_cup").robot.cameras[cam].far
            assert 0.0 < depth[()].min() and depth[()].max() <= far + 1e-3
            assert rgb[()].std() > 5.0, f"{cam} images are blank"
        names = json.loads(g.attrs["seg_names"])
        assert set(np.unique(g["obs/eyes_seg"][()]).astype(str)) <= set(names)
        assert {"cup", "dining_table", "r1"} <= set(names.values())
        assert g["obs/pointcloud_xyz"].shape == (T, POINTS, 3) and g["obs/pointcloud_xyz"].dtype == np.float32
        assert g["obs/pointcloud_rgb"].shape == (T, POINTS, 3) and g["obs/pointcloud_rgb"].dtype == np.uint8
        assert g["obs/pointcloud_seg"].shape == (T, POINTS) and g["obs/pointcloud_seg"].dtype == np.int32
        np.testing.assert_array_equal(g["obs_steps"][()], np.arange(0, g["states"].shape[0], EVERY))
        settings = json.loads(f["data"].attrs["render_obs"])
        assert settings["every"] == EVERY and settings["crop_base"] == [list(c) for c in DEFAULT_POINTCLOUD_CROP]
        assert settings["voxel_m"] == VOXEL_M and settings["points"] == POINTS


def test_every_k_stores_the_frames_of_those_steps(rendered: Path, tmp_path: Path) -> None:
    out = tmp_path / "every160.hdf5"
    render_dataset(SOURCE, out, RenderSettings(size=SIZE, every=2 * EVERY, points=POINTS), progress=False)
    with h5py.File(rendered) as a, h5py.File(out) as b:
        ga, gb = a["data/demo_0"], b["data/demo_0"]
        np.testing.assert_array_equal(gb["obs_steps"][()], ga["obs_steps"][::2])
        assert gb.attrs["obs_every"] == 2 * EVERY
        for key in ("eyes_rgb", "right_wrist_depth", "left_wrist_seg", "pointcloud_xyz", "pointcloud_seg"):
            np.testing.assert_array_equal(gb[f"obs/{key}"][()], ga[f"obs/{key}"][::2], err_msg=key)
        assert gb["obs/joint_pos"].shape == ga["obs/joint_pos"].shape  # the low-dim keys keep every step


def test_only_the_asked_modalities_are_written(tmp_path: Path) -> None:
    out = tmp_path / "depth.hdf5"
    assert render(out, SOURCE, "--cameras", "left_wrist", "--size", 32, "--every", 300, "--depth")[0] == 0
    with h5py.File(out) as f:
        added = {k for k in f["data/demo_0/obs"] if k.endswith(("_rgb", "_depth", "_seg")) or "pointcloud" in k}
    assert added == {"left_wrist_depth"}


def test_the_voxel_option_is_recorded(tmp_path: Path) -> None:
    out = tmp_path / "cloud.hdf5"
    assert render(out, SOURCE, "--size", 32, "--every", 300, "--pointcloud", 64, "--voxel", 0)[0] == 0
    with h5py.File(out) as f:
        assert json.loads(f["data"].attrs["render_obs"])["voxel_m"] == 0.0
        assert f["data/demo_0/obs/pointcloud_xyz"].shape == (3, 64, 3) and "data/demo_0/obs/eyes_rgb" not in f


def test_byte_identical_with_one_and_two_workers(tmp_path: Path) -> None:
    settings = RenderSettings(size=32, every=20, points=256)  # 33 frames: three jobs of 16
    one, two, again = tmp_path / "one.hdf5", tmp_path / "two.hdf5", tmp_path / "again.hdf5"
    render_dataset(SOURCE, one, settings, workers=1, progress=False)
    render_dataset(SOURCE, again, settings, workers=1, progress=False)
    render_dataset(SOURCE, two, settings, workers=2, progress=False)
    assert sha256(one) == sha256(again) == sha256(two)


# ------------------------------------------------------------------------------------------ bad input
@pytest.fixture()
def stateless(tmp_path: Path) -> Path:
    path = tmp_path / "no_states.hdf5"
    shutil.copyfile(SOURCE, path)
    with h5py.File(path, "r+") as f:
        del f["data/demo_0/states"]
    return path


@pytest.mark.parametrize(("flags", "expected"), [
    (["--cameras", "eyes", "nose"], "unknown camera 'nose'; valid cameras are: eyes, left_wrist, right_wrist"),
    (["--size", "0"], "--size must be at least 1, got 0"),
    (["--size", "-4"], "--size must be at least 1, got -4"),
    (["--every", "0"], "--every must be at least 1, got 0"),
    (["--workers", "0"], "--workers must be at least 1, got 0"),
    (["--pointcloud", "64", "--voxel", "-0.01"], "--voxel must be at least 0.0, got -0.01"),
])
def test_bad_arguments_fail_in_one_line_and_write_nothing(tmp_path: Path, flags: list[str], expected: str) -> None:
    out = tmp_path / "out.hdf5"
    code, err = render(out, SOURCE, *flags)
    assert code != 0 and expected in err and "Traceback" not in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_a_dataset_without_states_is_refused(tmp_path: Path, stateless: Path) -> None:
    out = tmp_path / "out.hdf5"
    code, err = render(out, stateless)
    assert code != 0 and "data/demo_0/states" in err and "is missing" in err
    assert not out.exists()


def test_a_missing_input_is_refused(tmp_path: Path) -> None:
    code, err = render(tmp_path / "out.hdf5", tmp_path / "nope.hdf5")
    assert code != 0 and "nope.hdf5" in err and "does not exist" in err
    assert list(tmp_path.iterdir()) == []


def test_an_existing_output_is_never_overwritten(tmp_path: Path) -> None:
    out = tmp_path / "out.hdf5"
    out.write_bytes(b"keep me")
    code, err = render(out, SOURCE, "--size", 32)
    assert code != 0 and "exists already" in err and str(out) in err
    assert out.read_bytes() == b"keep me"


def test_an_interrupted_run_leaves_no_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = obs_dataset.render_frames
    calls = []

    def fail_second_job(*args):
        calls.append(args)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(obs_dataset, "render_frames", fail_second_job)
    out = tmp_path / "out.hdf5"
    with pytest.raises(KeyboardInterrupt):
        render_dataset(SOURCE, out, RenderSettings(size=32, every=20), progress=False)
    assert len(calls) == 2 and list(tmp_path.iterdir()) == []


def test_the_command_runs_as_a_module(tmp_path: Path, stateless: Path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "momagen.render_obs"]
    ok = subprocess.run([*cmd, str(SOURCE), "--out", str(tmp_path / "a.hdf5"), "--size", "32", "--every", "300"],
                        capture_output=True, text=True, env=env, cwd=ROOT)
    assert ok.returncode == 0, ok.stderr
    with h5py.File(tmp_path / "a.hdf5") as f:
        assert f["data/demo_0/obs/eyes_rgb"].shape == (3, 32, 32, 3)
    bad = subprocess.run([*cmd, str(stateless), "--out", str(tmp_path / "b.hdf5")], capture_output=True, text=True,
                         env=env, cwd=ROOT)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "states" in bad.stderr
    assert not (tmp_path / "b.hdf5").exists()


# ------------------------------------------------------------------------------------------ the crop box field
@pytest.mark.parametrize(("crop", "field", "words"), [
    ("{min: [0, 0, 0]}", "pointcloud_crop.max", "is required"),
    ("{min: [0, 0], max: [1, 1, 1]}", "pointcloud_crop.min", "expected [x, y, z]"),
    ("{min: [0, 0, 2], max: [1, 1, 1]}", "pointcloud_crop", "must be below max"),
    ("{min: [0, 0, 0], max: [1, 1, x]}", "pointcloud_crop.max", "expected a number"),
])
def test_a_bad_crop_box_names_the_file_and_field(tmp_path: Path, crop: str, field: str, words: str) -> None:
    task = tmp_path / "task.yaml"
    task.write_text((ROOT / "tasks" / "pick_cup" / "task.yaml").read_text() + f"pointcloud_crop: {crop}\n")
    with pytest.raises(SpecError) as info:
        load_task(task)
    assert info.value.file == str(task) and info.value.field == field and words in str(info.value)


def test_a_crop_box_in_the_task_is_read(tmp_path: Path) -> None:
    task = tmp_path / "task.yaml"
    task.write_text((ROOT / "tasks" / "pick_cup" / "task.yaml").read_text()
                    + "pointcloud_crop: {min: [0, -0.5, 0.2], max: [1.2, 0.5, 1.5]}\n")
    assert load_task(task).pointcloud_crop == ((0.0, -0.5, 0.2), (1.2, 0.5, 1.5))
    assert load_task("pick_cup").pointcloud_crop == DEFAULT_POINTCLOUD_CROP


# ------------------------------------------------------------------------------------------ momagen.search --obs
OBS_SETTINGS = RenderSettings(size=32, every=40, points=256)
SEARCH = [sys.executable, "-m", "momagen.search", "--task", "pick_cup", "--level", "D0", "--seed", "3", "--num-demos",
          "1", "--max-attempts", "1"]  # attempt 0 of seed 3 succeeds (tests/test_search.py)


def search(out: Path, *flags: str) -> Path:
    proc = subprocess.run([*SEARCH, "--out", str(out), *flags], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"}, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out / "dataset.hdf5"


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return search(tmp_path_factory.mktemp("gen") / "run", "--obs", "rgb,depth,seg,pointcloud", "--obs-size", "32",
                  "--obs-every", "40", "--obs-points", "256")


def _strip_obs(path: Path) -> None:
    """Remove what rendering added to a dataset, so that render_obs can render it again."""
    with h5py.File(path, "r+") as f:
        del f["data"].attrs["render_obs"]
        for g in f["data"].values():
            for key in OBS_SETTINGS.keys(OBS_SETTINGS.size):
                del g["obs"][key]
            del g["obs_steps"]
            del g.attrs["obs_every"], g.attrs["seg_names"]


def test_search_obs_writes_what_render_obs_writes(generated: Path, tmp_path: Path) -> None:
    with h5py.File(generated) as f:
        g = f["data/demo_0"]
        T = len(range(0, g["states"].shape[0], 40))
        for key, (shape, dtype) in OBS_SETTINGS.keys(32).items():
            assert (g[f"obs/{key}"].shape, g[f"obs/{key}"].dtype) == ((T, *shape), dtype), key
        assert g["obs/eyes_rgb"][()].std() > 5.0
    bare, again = tmp_path / "bare.hdf5", tmp_path / "again.hdf5"
    shutil.copyfile(generated, bare)
    _strip_obs(bare)
    render_dataset(bare, again, OBS_SETTINGS, progress=False)
    with h5py.File(generated) as a, h5py.File(again) as b:
        assert a["data"].attrs["render_obs"] == b["data"].attrs["render_obs"]
        ga, gb = a["data/demo_0"], b["data/demo_0"]
        assert ga.attrs["seg_names"] == gb.attrs["seg_names"] and ga.attrs["obs_every"] == gb.attrs["obs_every"]
        np.testing.assert_array_equal(ga["obs_steps"][()], gb["obs_steps"][()])
        for key in [*OBS_SETTINGS.keys(32), "joint_pos"]:
            assert ga[f"obs/{key}"][()].tobytes() == gb[f"obs/{key}"][()].tobytes(), key


def test_search_obs_leaves_the_generated_demo_unchanged(generated: Path, tmp_path: Path) -> None:
    plain = search(tmp_path / "plain")
    with h5py.File(generated) as a, h5py.File(plain) as b:
        for key in ("actions", "states", "obs/proprio"):
            np.testing.assert_array_equal(a[f"data/demo_0/{key}"][()], b[f"data/demo_0/{key}"][()], err_msg=key)


def test_an_interrupted_render_removes_the_kept_demo(generated: Path, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    from momagen import search as search_cli
    from momagen.io.demos import DatasetInfo, DemoWriter, list_demos

    path = tmp_path / "dataset.hdf5"
    shutil.copyfile(generated, path)
    demo = load_demo(path)
    a = demo.attrs
    info = DatasetInfo(task=a["task"], robot=a["robot"], backend=a["backend"], backend_config=a["backend_config"],
                       control_hz=a["control_hz"], task_path=a["task_path"])
    task = task_for_demo(demo)
    real = obs_dataset.render_frames

    def interrupted(*args):
        raise KeyboardInterrupt

    with DemoWriter(path, info, mode="a") as writer:
        total = int(writer.file["data"].attrs["total"])
        monkeypatch.setattr(obs_dataset, "render_frames", interrupted)
        with pytest.raises(KeyboardInterrupt):
            writer.append(demo, fill=search_cli.obs_filler(writer, demo, task, OBS_SETTINGS))
        assert list(writer.file["data"]) == ["demo_0"] and int(writer.file["data"].attrs["total"]) == total
    assert list_demos(path) == ["demo_0"]
    monkeypatch.setattr(obs_dataset, "render_frames", real)
    with DemoWriter(path, info, mode="a") as writer:
        writer.append(demo, fill=search_cli.obs_filler(writer, demo, task, OBS_SETTINGS))
    assert list_demos(path) == ["demo_0", "demo_1"]
    with h5py.File(path) as f:  # the same demo rendered twice, in the search and after it
        assert int(f["data"].attrs["total"]) == 2 * total
        for key in OBS_SETTINGS.keys(32):
            np.testing.assert_array_equal(f[f"data/demo_0/obs/{key}"][()], f[f"data/demo_1/obs/{key}"][()], err_msg=key)


@pytest.mark.parametrize(("flags", "expected"), [
    (["--obs", "rgb,nose"], "unknown observation 'nose'; valid observations are: depth, pointcloud, rgb, seg"),
    (["--obs", "--obs-cameras", "eyes", "nose"], "unknown camera 'nose'"),
    (["--obs", "rgb", "--obs-size", "0"], "argument --obs-size: expected a count at least 1, got 0"),
    (["--obs", "pointcloud", "--obs-points", "0"], "argument --obs-points: expected a count at least 1, got 0"),
    (["--obs-size", "64"], "--obs-size needs --obs"),
])
def test_bad_search_obs_options_fail_before_generating(tmp_path: Path, flags: list[str], expected: str) -> None:
    proc = subprocess.run([*SEARCH, "--out", str(tmp_path / "x"), *flags], capture_output=True, text=True, timeout=120,
                          cwd=ROOT)
    err = " ".join(proc.stderr.split())
    assert proc.returncode == 2 and expected in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()
