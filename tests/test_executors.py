"""Executors (momagen.executors): the same dataset in-process, on local processes and on a Ray
cluster started on 127.0.0.1 by the fixture; a Ray worker killed mid-attempt costs only that attempt."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading

import pytest
from test_resume import assert_same_run

from momagen.executors.attempt import AttemptRunner, RunSpec
from momagen.tamp.config import GenerationConfig
from momagen.taskspec.task import load_task

ray = pytest.importorskip("ray")
PORT = 6391
SEARCH = [sys.executable, "-m", "momagen.search", "--task", "pick_cup", "--level", "D0", "--num-demos", "2",
          "--seed", "3"]


@pytest.fixture(scope="module")
def cluster():
    """A one-node Ray cluster on 127.0.0.1 (2 CPUs), as ``ray start`` on a head node makes one."""
    ray_bin = shutil.which("ray") or os.path.join(os.path.dirname(sys.executable), "ray")
    subprocess.run([ray_bin, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(PORT),
                    "--num-cpus", "2", "--include-dashboard", "false", "--disable-usage-stats"],
                   check=True, capture_output=True, timeout=180)
    yield f"127.0.0.1:{PORT}"
    if ray.is_initialized():
        ray.shutdown()
    subprocess.run([ray_bin, "stop", "--force"], capture_output=True, timeout=120)


def test_every_executor_writes_the_same_dataset(tmp_path, cluster):
    runs = {"inproc": [], "local2": ["--workers", "2"],
            "ray2": ["--executor", "ray", "--workers", "2", "--ray-address", cluster]}
    for name, extra in runs.items():
        proc = subprocess.run([*SEARCH, *extra, "--out", str(tmp_path / name)], capture_output=True, text=True,
                              timeout=600)
        assert proc.returncode == 0, (name, proc.stderr[-3000:])
    assert_same_run(tmp_path / "inproc", tmp_path / "local2")
    assert_same_run(tmp_path / "inproc", tmp_path / "ray2")


def test_a_killed_ray_worker_costs_only_its_attempt(cluster):
    from momagen.executors.ray_executor import RayAttempts

    task = load_task("pick_cup")
    spec = RunSpec.of(task, "D0", "momagen", "pybullet", 3, GenerationConfig(), False)
    executor = RayAttempts(spec, 1, cluster)
    try:
        pid = executor.worker_pids()[0]
        killer = threading.Timer(1.5, os.kill, (pid, signal.SIGKILL))  # mid-attempt: one takes a few seconds
        killer.start()
        outcomes = list(executor.outcomes(range(2)))
        killer.join()
        assert executor.worker_pids()[0] != pid  # a new worker took over
    finally:
        executor.close()
    local = AttemptRunner(task, "D0", "momagen", "pybullet", 3, GenerationConfig())
    try:
        expected = [local.run(i) for i in range(2)]
    finally:
        local.close()
    assert [o.index for o in outcomes] == [0, 1]
    for got, want in zip(outcomes, expected):  # the killed attempt was run again, to the same result
        assert (got.result.success, got.result.failure, got.result.steps) == \
            (want.result.success, want.result.failure, want.result.steps)
