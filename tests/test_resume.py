"""``momagen.search --resume`` after SIGKILL and SIGTERM at random moments ends with the dataset and
the attempt log of an uninterrupted run; the experiment grid resumes inside a cell."""

from __future__ import annotations

import json
import random
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from momagen.io.demos import list_demos, load_demo

SEARCH = [sys.executable, "-m", "momagen.search", "--task", "pick_cup", "--level", "D0", "--num-demos", "3",
          "--seed", "3"]


def contents(path: Path) -> dict[str, object]:
    """Every array and attribute of an HDF5 file by name (attributes as ``name.attrs.key``)."""
    out: dict[str, object] = {}
    with h5py.File(path, "r") as f:
        def visit(name: str, obj) -> None:
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]
            for key, value in obj.attrs.items():
                out[f"{name}.attrs.{key}"] = value
        visit("/", f)
        f.visititems(visit)
    return out


def assert_same_run(a: Path, b: Path) -> None:
    ca, cb = contents(a / "dataset.hdf5"), contents(b / "dataset.hdf5")
    assert sorted(ca) == sorted(cb)
    for key in ca:
        assert np.array_equal(np.asarray(ca[key]), np.asarray(cb[key])), key
    sa, sb = (json.loads((r / "stats.json").read_text()) for r in (a, b))
    for key in ("attempts", "successes", "success_rate", "failures", "visibility_nav", "seed"):
        assert sa[key] == sb[key], key
    strip = [[{k: v for k, v in e.items() if k not in ("seconds", "parts")} for e in s["attempt_log"]] for s in (sa, sb)]
    assert strip[0] == strip[1]


@pytest.fixture(scope="module")
def whole(tmp_path_factory) -> Path:
    """The uninterrupted run."""
    out = tmp_path_factory.mktemp("resume") / "whole"
    proc = subprocess.run([*SEARCH, "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_killed_and_terminated_runs_resume_to_the_uninterrupted_run(tmp_path, whole):
    out = tmp_path / "interrupted"
    rng = random.Random()
    moments = []
    for signum in (signal.SIGKILL, signal.SIGTERM, signal.SIGKILL):
        args = [*SEARCH, "--out", str(out)] + (["--resume"] if out.exists() else [])
        run = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        delay = rng.uniform(2.0, 8.0)
        moments.append((signum.name, round(delay, 2)))
        try:
            run.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            run.send_signal(signum)
        _, err = run.communicate(timeout=300)
        if signum == signal.SIGTERM and run.returncode != 0:
            # A signal is never swallowed: 130 from the run, or SIGTERM's own default action when it
            # came before the handlers were installed or during interpreter shutdown after the run
            # (Python restores the default handlers then; seen on a loaded machine).
            assert run.returncode in (130, -signal.SIGTERM), err[-3000:]
        if (out / "dataset.hdf5").exists():
            with h5py.File(out / "dataset.hdf5", "r") as f:  # whole demos only, at any moment
                assert all(k.startswith("demo_") for k in f["data"])
    proc = subprocess.run([*SEARCH, "--out", str(out), "--resume"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (moments, proc.stderr[-3000:])
    assert_same_run(whole, out)


def small_files(limit: int):
    def apply() -> None:  # a full disk, as this process sees one: writes past ``limit`` bytes fail (EFBIG)
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return apply


def test_a_full_disk_is_one_error_and_the_run_resumes(tmp_path, whole):
    out = tmp_path / "full"
    size = (whole / "dataset.hdf5").stat().st_size
    proc = subprocess.run([*SEARCH, "--out", str(out)], capture_output=True, text=True, timeout=600,
                          preexec_fn=small_files(size))  # room for 3 demos, less the margin kept
    assert proc.returncode == 2, proc.stderr[-3000:]
    err = " ".join(proc.stderr.split())
    assert "Traceback" not in err and "dataset.hdf5: no space for another demo" in err and "--resume" in err
    demos = list_demos(out / "dataset.hdf5")
    assert 1 <= len(demos) < 3
    for i in range(len(demos)):
        load_demo(out / "dataset.hdf5", i)  # whole and checksummed
    proc = subprocess.run([*SEARCH, "--out", str(out), "--resume"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert_same_run(whole, out)


def test_resume_refuses_other_settings(tmp_path):
    out = tmp_path / "run"
    subprocess.run([*SEARCH[:-4], "--num-demos", "1", "--seed", "3", "--out", str(out)], check=True,
                   capture_output=True, timeout=600)
    proc = subprocess.run([*SEARCH[:-4], "--num-demos", "2", "--seed", "4", "--out", str(out), "--resume"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "cannot resume" in proc.stderr and "seed" in proc.stderr


def test_grid_resumes_inside_a_cell(tmp_path):
    from momagen.evaluation.experiment import Cell, finished_stats, run_grid

    cell = Cell("pick_cup", "D0", "momagen", 2)
    root = tmp_path / "grid"
    launched: list[list[str]] = []

    def search(part, seed, out):
        from momagen.evaluation.experiment import search_command

        cmd = search_command(part, seed, out)
        launched.append(cmd)
        return cmd

    proc = subprocess.Popen([sys.executable, "-m", "momagen.experiment", "--tasks", "pick_cup", "--levels", "D0",
                             "--methods", "momagen", "--attempts", "2", "--workers", "2", "--out", str(root)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    part = root / "pick_cup" / "D0" / "momagen" / "parts" / "0000-0000"
    deadline = time.time() + 300
    while time.time() < deadline and not (part / "stats.json").exists():
        time.sleep(0.2)
    proc.kill()  # kill -9: its search workers must die with it
    proc.wait()
    time.sleep(1.0)
    assert (root / "pick_cup" / "D0" / "momagen" / "plan.json").exists()
    assert subprocess.run(["pgrep", "-f", str(root)], capture_output=True).stdout == b""  # no orphans left
    failed = run_grid([cell], root, 2, 0, command=search, echo=lambda line: None)
    assert failed == [] and len(launched) <= 2 and all("--resume" in c for c in launched)
    stats = finished_stats(cell, root)
    assert stats is not None and [a["attempt"] for a in stats["attempt_log"]] == [0, 1]
