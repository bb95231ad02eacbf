"""`make demo`'s scripted run: the cup is picked, and the files the README lists are written."""

from __future__ import annotations

import json
import subprocess
import sys

from test_rerun_log import entities


def test_scripted_demo_picks_the_cup_and_writes_its_files(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.run([sys.executable, "-m", "momagen.authoring.scripted_demo", "--out", str(out), "--frame-every", "15"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["held"] == "cup" and summary["cup_lift_m"] >= 0.10
    assert summary["phase_steps"]["drive_and_look"] > 30  # it really drives to the table
    assert (out / "demo.mp4").stat().st_size > 10_000
    found = entities(out / "demo.rrd")
    assert "/world/bodies/cup" in found and "/world/robot/cameras/eyes/rgb" in found


def test_demo_rejects_an_unknown_backend(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "momagen.authoring.scripted_demo", "--out", str(tmp_path), "--backend", "mujoco"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "unknown backend 'mujoco'" in proc.stderr and "pybullet" in proc.stderr
    assert "Traceback" not in proc.stderr
