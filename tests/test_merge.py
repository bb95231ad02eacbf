"""``python -m momagen.merge``: demos of same-settings datasets in order, checksums kept, a clear error otherwise."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from momagen.errors import MomagenError
from momagen.io.demos import DatasetInfo, DemoWriter, list_demos, load_demo
from momagen.io.merge import merge
from momagen.taskspec.task import load_task

SOURCE = load_task("pick_cup").source_demo


def dataset(path: Path, copies: int, seed: int = 0, level: str = "D0") -> Path:
    demo = load_demo(SOURCE)
    a = demo.attrs
    info = DatasetInfo(task=a["task"], robot=a["robot"], backend=a["backend"], backend_config=a["backend_config"],
                       control_hz=a["control_hz"], level=level, method="momagen", seed=seed)
    with DemoWriter(path, info) as writer:
        for k in range(copies):
            writer.append(demo, {"copy": k})
    return path


def test_merged_demos_come_in_order_with_their_attributes(tmp_path):
    a, b = dataset(tmp_path / "a.hdf5", 2, seed=1), dataset(tmp_path / "b.hdf5", 1, seed=2)
    assert merge([a, b], tmp_path / "c.hdf5") == 3
    out = tmp_path / "c.hdf5"
    assert list_demos(out) == ["demo_0", "demo_1", "demo_2"]
    with h5py.File(out, "r") as f:
        assert [f[f"data/demo_{i}"].attrs["copy"] for i in range(3)] == [0, 1, 0]
        assert f.attrs["seed"] == -1 and f["data/demo_2/actions"].fletcher32
        assert f["data"].attrs["total"] == 3 * load_demo(SOURCE).num_steps
    np.testing.assert_array_equal(load_demo(out, 2).actions, load_demo(SOURCE).actions)


def test_datasets_of_other_settings_are_refused(tmp_path):
    a, b = dataset(tmp_path / "a.hdf5", 1), dataset(tmp_path / "b.hdf5", 1, level="D1")
    with pytest.raises(MomagenError, match="differ in level"):
        merge([a, b], tmp_path / "c.hdf5")
    assert not (tmp_path / "c.hdf5").exists()


def test_the_command_refuses_an_existing_output_in_one_line(tmp_path):
    a, b = dataset(tmp_path / "a.hdf5", 1), dataset(tmp_path / "b.hdf5", 1)
    (tmp_path / "c.hdf5").write_text("keep me")
    proc = subprocess.run([sys.executable, "-m", "momagen.merge", str(a), str(b), "--out", str(tmp_path / "c.hdf5")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "already exists" in proc.stderr and "Traceback" not in proc.stderr
    assert (tmp_path / "c.hdf5").read_text() == "keep me"
