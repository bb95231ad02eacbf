"""Executors (momagen.executors): the same dataset in-process, on local processes and on a Ray
cluster started on 127.0.0.1 by the fixture; a Ray worker killed mid-attempt costs only that attempt."""

from __future__ import annotations

import os
import secrets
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
def cluster(tmp_path_factory):
    """A one-node Ray cluster on 127.0.0.1 (2 CPUs), as ``ray start`` on a head node makes one, with
    its own authentication token (Ray 2.61 refuses to start a cluster without one): a file that
    ``RAY_AUTH_TOKEN_PATH`` names for ``ray start``, this process and the commands it runs."""
    ray_bin = shutil.which("ray") or os.path.join(os.path.dirname(sys.executable), "ray")
    token = tmp_path_factory.mktemp("ray") / "auth_token"
    token.write_text(secrets.token_hex(32))
    with pytest.MonkeyPatch.context() as env:
        env.setenv("RAY_AUTH_TOKEN_PATH", str(token))
        proc = subprocess.run([ray_bin, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(PORT),
                               "--num-cpus", "2", "--include-dashboard", "false", "--disable-usage-stats"],
                              capture_output=True, text=True, timeout=180)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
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


def expected_outcomes(indices) -> list[tuple]:
    local = AttemptRunner(load_task("pick_cup"), "D0", "momagen", "pybullet", 3, GenerationConfig())
    try:
        return [(o.index, o.result.success, o.result.failure, o.result.steps) for o in map(local.run, indices)]
    finally:
        local.close()


def test_a_killed_local_worker_costs_only_its_attempts():
    from momagen.executors.local import ProcessPoolAttempts

    spec = RunSpec.of(load_task("pick_cup"), "D0", "momagen", "pybullet", 3, GenerationConfig(), False)
    executor = ProcessPoolAttempts(spec, 2)
    try:
        outcomes = executor.outcomes(range(3))
        first = next(outcomes)  # the workers are up and busy with attempts 1 and 2 now
        victim = next(iter(executor._pool._processes.values())).pid
        os.kill(victim, signal.SIGKILL)
        rest = list(outcomes)
    finally:
        executor.close()
    got = [(o.index, o.result.success, o.result.failure, o.result.steps) for o in [first, *rest]]
    assert got == expected_outcomes(range(3))  # the lost attempts ran again, to the same results


def test_the_grid_runs_a_cell_on_ray(tmp_path, cluster):
    proc = subprocess.run([sys.executable, "-m", "momagen.experiment", "--tasks", "pick_cup", "--levels", "D0",
                           "--methods", "momagen", "--attempts", "2", "--workers", "2", "--seed", "3", "--executor", "ray",
                           "--ray-address", cluster, "--out", str(tmp_path / "grid")],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    import json

    stats = json.loads((tmp_path / "grid" / "pick_cup" / "D0" / "momagen" / "stats.json").read_text())
    assert stats["complete"] and [a["attempt"] for a in stats["attempt_log"]] == [0, 1]
    assert [(a["attempt"], a["success"], a["failure"], a["steps"]) for a in stats["attempt_log"]] == \
        expected_outcomes(range(2))
