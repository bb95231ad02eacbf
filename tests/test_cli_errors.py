"""Bad input to every command (momagen.cli, momagen.tamp.config): one error paragraph naming the
argument, file or field and what was expected, exit 2, no traceback, and no --out folder made."""

from __future__ import annotations

import fcntl
import json
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from momagen.cli import SEED_LIMIT
from momagen.taskspec.task import load_task

SOURCE = load_task("pick_cup").source_demo
SEARCH = ["momagen.search", "--task", "pick_cup", "--level", "D0"]
READ_ONLY = "/proc/momagen-out"  # cannot be created even by root


def config(tmp: Path, text: str | bytes) -> str:
    path = tmp / "config.yaml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return str(path)


def scene_not_json(tmp: Path) -> str:
    path = tmp / "bad_scene.hdf5"
    shutil.copy(SOURCE, path)
    with h5py.File(path, "a") as f:
        f["data/demo_0"].attrs["scene"] = "{not json"
    return str(path)


def task_of_another_robot(tmp: Path) -> str:
    """pick_cup (with its R1 source demo) for a copy of R1 named ``r1b``: the demo's robot is not the task's."""
    robot = tmp / "r1b"
    shutil.copytree(Path(load_task("pick_cup").robot.urdf_path).parent, robot)
    (robot / "robot.yaml").write_text((robot / "robot.yaml").read_text().replace("name: r1\n", "name: r1b\n", 1))
    task = tmp / "pick_cup_r1b"
    shutil.copytree(SOURCE.parent, task)
    (task / "task.yaml").write_text((task / "task.yaml").read_text().replace("robot: r1\n",
                                                                             f"robot: {robot / 'robot.yaml'}\n", 1))
    return str(task / "task.yaml")


def bad_stats(tmp: Path) -> str:
    root = tmp / "grid"
    cell = root / "pick_cup" / "D0" / "momagen"
    cell.mkdir(parents=True)
    stats = {"task": "pick_cup", "level": "D0", "method": "momagen", "attempts": "many", "successes": 1,
             "failures": {}, "time": {"total_s": 1.0, "by_component": {}}, "visibility_nav": {"per_demo": []}}
    (cell / "stats.json").write_text(json.dumps(stats))
    return str(root)


def good_stats(tmp: Path) -> str:
    root = tmp / "grid"
    cell = root / "pick_cup" / "D0" / "momagen"
    cell.mkdir(parents=True)
    stats = {"task": "pick_cup", "level": "D0", "method": "momagen", "attempts": 2, "successes": 1,
             "success_rate": 0.5, "seed": 0, "failures": {"arm_ik": 1},
             "time": {"total_s": 1.0, "per_success_s": 1.0, "by_component": {"other": 1.0}},
             "visibility_nav": {"mean": 0.5, "per_demo": [0.5]}, "attempt_log": []}
    (cell / "stats.json").write_text(json.dumps(stats))
    return str(root)


def a_file(tmp: Path) -> str:
    (tmp / "plain.txt").write_text("x")
    return str(tmp / "plain.txt")


# (command with {tmp} and {out} placeholders or callables of tmp, words the error must contain)
CASES = {
    "negative seed": ([*SEARCH, "--seed", "-1"], ["--seed", "[0, 4294967296)", "-1"]),
    "huge seed": ([*SEARCH, "--seed", str(SEED_LIMIT)], ["--seed", str(SEED_LIMIT)]),
    "seed not a number": ([*SEARCH, "--seed", "abc"], ["--seed", "'abc'"]),
    "attempt -1": ([*SEARCH, "--attempt", "-1"], ["--attempt", "-1"]),
    "first attempt -3": ([*SEARCH, "--first-attempt", "-3"], ["--first-attempt", "-3"]),
    "attempt range past 2**32": ([*SEARCH, "--first-attempt", str(SEED_LIMIT - 1), "--max-attempts", "2"],
                                 ["--first-attempt + --max-attempts"]),
    "zero demos": ([*SEARCH, "--num-demos", "0"], ["--num-demos", "at least 1", "0"]),
    "negative demos": ([*SEARCH, "--num-demos", "-1"], ["--num-demos", "at least 1"]),
    "negative max attempts": ([*SEARCH, "--max-attempts", "-5"], ["--max-attempts", "at least 1"]),
    "zero max attempts": ([*SEARCH, "--max-attempts", "0"], ["--max-attempts", "at least 1"]),
    "zero obs stride": ([*SEARCH, "--obs", "--obs-every", "0"], ["--obs-every", "at least 1"]),
    "base_candidates 0": ([*SEARCH, "--config", lambda t: config(t, "base_candidates: 0\n")],
                          ["config.yaml", "base_candidates", "at least 1"]),
    "nav_visibility_every 0": ([*SEARCH, "--config", lambda t: config(t, "nav_visibility_every: 0\n")],
                               ["config.yaml", "nav_visibility_every", "at least 1"]),
    "drive_speed 2": ([*SEARCH, "--config", lambda t: config(t, "drive_speed: 2.0\n")],
                      ["config.yaml", "drive_speed", "at most 1"]),
    "binary config": ([*SEARCH, "--config", lambda t: config(t, bytes(range(256)))],
                      ["config.yaml", "not a text file"]),
    "config is a folder": ([*SEARCH, "--config", lambda t: str(t)], ["is a folder", "config"]),
    "missing config": ([*SEARCH, "--config", lambda t: str(t / "nope.yaml")], ["nope.yaml", "does not exist"]),
    "out is a file": ([*SEARCH, "--out", a_file], ["plain.txt", "is a file"]),
    "out under a file": ([*SEARCH, "--out", lambda t: a_file(t) + "/run"], ["plain.txt", "is a file"]),
    "out not writable": ([*SEARCH, "--num-demos", "1", "--out", READ_ONLY], ["cannot create the output folder",
                                                                              READ_ONLY]),
    "resume without out": ([*SEARCH, "--resume"], ["--resume needs --out"]),
    "unknown flag": ([*SEARCH, "--seeds", "3"], ["unrecognized arguments: --seeds"]),
    "replay: scene not JSON": (["momagen.replay", scene_not_json], ["bad_scene.hdf5", "data/demo_0.attrs.scene",
                                                                    "not JSON"]),
    "replay: file is a folder": (["momagen.replay", lambda t: str(t)], ["is a folder"]),
    "replay: missing file": (["momagen.replay", lambda t: str(t / "x.hdf5")], ["x.hdf5", "does not exist"]),
    "replay: not HDF5": (["momagen.replay", a_file], ["plain.txt", "not a readable HDF5"]),
    "replay: frame-every 0": (["momagen.replay", str(SOURCE), "--frame-every", "0"], ["--frame-every", "at least 1"]),
    "replay: demo -1": (["momagen.replay", str(SOURCE), "--demo", "-1"], ["--demo", "-1"]),
    "replay: video not writable": (["momagen.replay", str(SOURCE), "--video", READ_ONLY + "/v.mp4"],
                                   [READ_ONLY, "video cannot be written"]),
    "report: bad stats values": (["momagen.report", bad_stats], ["stats.json", "attempts", "a count", "many"]),
    "report: out not writable": (["momagen.report", good_stats, "--out", READ_ONLY], ["cannot write the report",
                                                                                       READ_ONLY]),
    "experiment: out is a file": (["momagen.experiment", "--tasks", "pick_cup", "--levels", "D0", "--methods",
                                   "momagen", "--attempts", "1", "--out", a_file], ["plain.txt", "is a file"]),
    "search: source demo of another robot": (["momagen.search", "--task", task_of_another_robot, "--level", "D0"],
                                             ["recorded on robot 'r1'", "runs robot 'r1b'", "not supported"]),
    "experiment: negative seed": (["momagen.experiment", "--seed", "-2", "--out", "{out}"], ["--seed", "-2"]),
}


def command(parts: list, tmp: Path) -> list[str]:
    return [str(p(tmp)) if callable(p) else p.replace("{out}", str(tmp / "out")) for p in parts]


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_one_error_with_exit_2(tmp_path, name):
    parts, words = CASES[name]
    args = command(parts, tmp_path)
    if parts[0] == "momagen.search" and "--out" not in parts and "--resume" not in parts:
        args += ["--out", str(tmp_path / "out")]
    proc = subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=300)
    err = " ".join(proc.stderr.split())
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and "error:" in proc.stderr
    for word in words:
        assert word in err, err
    assert not (tmp_path / "out").exists()  # nothing is created before every input is checked


def test_a_second_writer_on_one_folder_is_refused_by_name(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    with (out / ".lock").open("a+") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running momagen.search holds it
        held.write("4242\n")
        held.flush()
        proc = subprocess.run([sys.executable, "-m", *SEARCH, "--num-demos", "1", "--out", str(out)],
                              capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "another momagen.search (pid 4242) is writing into" in " ".join(proc.stderr.split())
