"""Rerun recordings hold what the README says they hold, at the documented entity paths."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from momagen.io.rerun_log import Recorder
from momagen.world.robot import load_robot
from momagen.world.scene import load_scene

DEMO_ROOM = Path(__file__).resolve().parents[1] / "momagen" / "scenes" / "demo_room.yaml"


def rerun_cli() -> str:
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else (shutil.which("rerun") or pytest.skip("rerun CLI not installed"))


def entities(path: Path) -> dict[str, set[str]]:
    """Entity path -> component columns, read back with ``rerun rrd print``."""
    out = subprocess.run([rerun_cli(), "rrd", "print", str(path)], capture_output=True, text=True, check=True).stdout
    found: dict[str, set[str]] = {}
    for m in re.finditer(r" - (/\S+) - data columns: \[([^\]]*)\]", out):
        found.setdefault(m.group(1), set()).update(m.group(2).split())
    return found


def test_recording_has_scene_robot_camera_and_text(tmp_path):
    spec = load_robot("r1")
    scene = load_scene(DEMO_ROOM)
    path = tmp_path / "run.rrd"
    h, w = 8, 10
    frame = SimpleNamespace(rgb=np.zeros((h, w, 3), np.uint8), depth_m=np.ones((h, w), np.float32),
                            segmentation=np.full((h, w), 3, np.int32), K=np.array([[5.0, 0, 5], [0, 5.0, 4], [0, 0, 1]]),
                            T_world_camera=np.eye(4))
    with Recorder(path) as rec:
        rec.log_scene(scene)
        rec.log_robot_model(spec)
        for step in range(3):
            rec.set_time("sim", step)
            rec.log_link_poses({link: np.eye(4) for link in rec.robot_links})
            rec.log_body_poses({"cup": np.eye(4)})
        rec.log_camera("world/robot/cameras/eyes", frame)
        rec.log_text("search/log", "attempt 0 failed: arm_ik")
    found = entities(path)
    assert "Cylinders3D:radii" in found["/world/bodies/cup/shapes/cylinders"]
    assert "Transform3D:translation" in found["/world/bodies/cup"]
    assert spec.arms["left"].palm_link in rec.robot_links
    assert f"/world/robot/{spec.arms['left'].palm_link}" in found
    assert any(k.startswith("/world/robot/cameras/eyes/") and "depth" in k for k in found)
    assert "TextLog:text" in found["/search/log"]
