"""`python -m momagen.search` end to end on pick_cup D0: outputs, determinism, interruption, errors."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from dataclasses import replace

import h5py
import numpy as np
import pytest

from momagen.io.demos import list_demos, load_demo
from momagen.io.replay import backend_config_for, replay_demo
from momagen.sim_backends import BackendConfig, SapienBackend
from momagen.taskspec.task import load_task

SEARCH = [sys.executable, "-m", "momagen.search", "--task", "pick_cup", "--level", "D0"]
STATS_KEYS = {"task", "level", "method", "backend", "renderer", "seed", "attempts", "successes", "success_rate", "visibility_nav",
              "failures", "replay_audit", "time"}


def run_search(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([*SEARCH, *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "run"
    proc = run_search("--num-demos", "2", "--max-attempts", "3", "--seed", "3", "--out", str(out), "--rerun")
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_outputs_and_stats(small_run):
    stats = json.loads((small_run / "stats.json").read_text())
    assert STATS_KEYS <= set(stats)
    assert stats["successes"] == 2 and stats["attempts"] >= 2
    assert set(stats["time"]["by_component"]) == {"base_sampling", "base_planning", "arm_ik", "arm_planning",
                                                  "simulation", "other"}
    assert 0.0 <= stats["visibility_nav"]["mean"] <= 1.0 and len(stats["visibility_nav"]["per_demo"]) == 2
    mode = "physical"  # pick_cup's objects are held by friction (the default), and that is on the stats and on every dataset
    assert stats["grasp_mode"] == mode
    with h5py.File(small_run / "dataset.hdf5", "r") as f:
        assert f.attrs["task"] == "pick_cup" and f.attrs["level"] == "D0" and f.attrs["method"] == "momagen"
        assert f.attrs["grasp_mode"] == mode and f["data"].attrs["grasp_mode"] == mode
        demo = f["data/demo_0"]
        assert demo["actions"].shape[1] == 21 and demo["states"].shape[0] == demo["actions"].shape[0]
        assert {"eef_pose", "base_pose", "object_poses", "subtask_boundaries"} <= set(demo["datagen_info"])
    assert (small_run / "search.rrd").stat().st_size > 10_000


def test_each_attempts_time_is_split_into_parts_that_add_up(small_run):
    from momagen.tamp.tree import PARTS

    stats = json.loads((small_run / "stats.json").read_text())
    for entry in stats["attempt_log"]:
        parts, seconds = entry["parts"], entry["seconds"]
        assert set(parts) == set(PARTS) and all(v >= -1e-3 for v in parts.values()), parts
        # the parts are the attempt's whole wall time: at least the components timed inside it
        assert sum(parts.values()) >= sum(seconds.values()) - 0.01
        kept = parts["simulation_kept"]
        assert (kept > 0) == entry["success"]
        assert kept + parts["simulation_abandoned"] == pytest.approx(seconds["simulation"], abs=0.01)
        if entry["audit"] is not None:  # re-run open loop by the replay audit
            assert parts["replay_check"] > 0 and entry["audit"]["ok"]
    assert stats["time"]["by_part"]["simulation_kept"] == pytest.approx(
        sum(e["parts"]["simulation_kept"] for e in stats["attempt_log"]), abs=0.01)


def test_generated_demos_replay_to_success(small_run):
    task = load_task("pick_cup")
    for i in range(len(list_demos(small_run / "dataset.hdf5"))):
        result = replay_demo(load_demo(small_run / "dataset.hdf5", i), task)
        assert result.success, result.reason


def test_generation_on_sapien_names_its_backend_and_renderer(tmp_path):
    """A ``backend: sapien`` config generates on SAPIEN: the dataset and stats name the backend and its
    renderer, and a replay without ``--backend`` runs on SAPIEN again and succeeds."""
    from momagen.sim_backends.sapien_backend import tgs_position_iterations

    config = tmp_path / "gen.yaml"
    config.write_text("backend: sapien\n")
    out = tmp_path / "sapien"
    proc = run_search("--num-demos", "1", "--max-attempts", "1", "--seed", "0", "--config", str(config),
                      "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-3000:]
    stats = json.loads((out / "stats.json").read_text())
    assert stats["successes"] == 1, stats["attempt_log"]
    assert (stats["backend"], stats["renderer"]) == ("sapien", SapienBackend.renderer)
    with h5py.File(out / "dataset.hdf5", "r") as f:
        for attrs in (f.attrs, f["data"].attrs):
            assert (attrs["backend"], attrs["renderer"]) == ("sapien", SapienBackend.renderer)
        assert json.loads(f.attrs["config"])["backend"] == "sapien"
        # What PhysX solved with (TGS, capped position iterations), not just the generic count.
        assert json.loads(f.attrs["solver"]) == SapienBackend.solver_settings(
            BackendConfig.from_dict(json.loads(f.attrs["backend_config"])))
        assert json.loads(f.attrs["solver"])["position_iterations"] == tgs_position_iterations(100)
    result = replay_demo(load_demo(out / "dataset.hdf5", 0), load_task("pick_cup"))
    assert result.backend == "sapien" and result.success, result.reason


def test_the_backend_flag_wins_over_the_config(tmp_path):
    config = tmp_path / "gen.yaml"
    config.write_text("backend: sapien\n")
    proc = run_search("--config", str(config), "--backend", "mujoco", "--out", str(tmp_path / "x"))
    assert proc.returncode == 2 and "unknown backend 'mujoco'" in proc.stderr and "Traceback" not in proc.stderr


def test_an_attempt_reruns_alone_identically(small_run, tmp_path):
    proc = run_search("--num-demos", "1", "--seed", "3", "--attempt", "0", "--out", str(tmp_path / "again"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    first = load_demo(small_run / "dataset.hdf5", 0)
    again = load_demo(tmp_path / "again" / "dataset.hdf5", 0)
    np.testing.assert_array_equal(first.actions, again.actions)
    np.testing.assert_array_equal(first.obs.q, again.obs.q)


def test_existing_output_is_not_overwritten(small_run):
    proc = run_search("--num-demos", "1", "--out", str(small_run))
    assert proc.returncode == 2 and "already exists" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize("args, words", [
    (["--level", "D9"], "valid levels are: D0, D1, D2"),
    (["--backend", "mujoco"], "pybullet"),
    (["--method", "magic"], "momagen_no_vis"),
])
def test_bad_names_list_the_valid_ones(tmp_path, args, words):
    proc = run_search("--out", str(tmp_path / "x"), *args)
    assert proc.returncode == 2 and words in proc.stderr and "Traceback" not in proc.stderr


def test_unknown_task(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "momagen.search", "--task", "make_tea", "--out", str(tmp_path / "x")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "pick_cup" in proc.stderr and "Traceback" not in proc.stderr


def test_sigterm_keeps_finished_demos_readable(tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen([*SEARCH, "--num-demos", "50", "--seed", "5", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 240
    while time.time() < deadline:
        stats = out / "stats.json"
        if stats.exists() and json.loads(stats.read_text() or "{}").get("successes", 0) >= 1:
            break
        time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=120)
    assert proc.returncode == 130
    demos = list_demos(out / "dataset.hdf5")
    assert len(demos) >= 1
    assert load_demo(out / "dataset.hdf5", 0).num_steps > 100
    assert json.loads((out / "stats.json").read_text())["successes"] == len(demos)


def keep_failed_run(out, *extra: str) -> dict:
    """mimicgen at D1 replays the source's base and interpolates the arm: pick_cup attempt 0 fails in
    contact after driving, so there is an execution to keep."""
    proc = subprocess.run([sys.executable, "-m", "momagen.search", "--task", "pick_cup", "--level", "D1", "--seed", "0",
                           "--method", "mimicgen", "--num-demos", "1", "--max-attempts", "1", "--keep-failed", *extra,
                           "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads((out / "stats.json").read_text())["attempt_log"][0]


def test_keep_failed_writes_each_failed_attempts_execution(tmp_path):
    out = tmp_path / "failed_run"
    entry = keep_failed_run(out)
    assert not entry["success"] and entry["steps"] == 0  # the search backed out of what it executed
    with h5py.File(out / "failed.hdf5", "r") as f:
        attrs = dict(f["data/demo_0"].attrs)
        steps = f["data/demo_0/actions"].shape[0]
    assert attrs["attempt"] == 0 and attrs["failure"] == entry["failure"] and attrs["reason"] == entry["reason"]
    assert steps > 30  # it drove and reached before failing
    demo = load_demo(out / "failed.hdf5")
    assert demo.num_steps == steps and demo.success is False
    assert not (out / "failed").exists()  # videos only with --video


@pytest.mark.slow
def test_keep_failed_with_video_films_each_failed_attempt(tmp_path):
    out = tmp_path / "failed_run"
    keep_failed_run(out, "--video")
    assert (out / "failed" / "attempt_0000.mp4").stat().st_size > 10_000


def test_video_needs_keep_failed(tmp_path):
    proc = run_search("--video", "--out", str(tmp_path / "x"))
    assert proc.returncode == 2 and "--video needs --keep-failed" in proc.stderr


def test_replaying_with_another_grasp_model_is_warned_about(small_run, caplog):
    demo = load_demo(small_run / "dataset.hdf5", 0)
    task = load_task("pick_cup")
    recorded = backend_config_for(demo)
    other = "physical" if recorded.grasp_mode == "assisted" else "assisted"
    with caplog.at_level("WARNING", logger="momagen.io.replay"):
        replay_demo(demo, task, config=replace(recorded, grasp_mode=other))
    assert f"was made with {recorded.grasp_mode} grasps and is replayed with {other} grasps" in caplog.text


def test_a_pybullet_pass_the_backend_vouches_for_is_its_open_loop_replay_bit_for_bit(tmp_path):
    config = tmp_path / "audit_all.yaml"
    config.write_text("replay_audit: 1\n")
    proc = run_search("--num-demos", "2", "--max-attempts", "3", "--seed", "3", "--config", str(config),
                      "--out", str(tmp_path / "run"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    stats = json.loads((tmp_path / "run" / "stats.json").read_text())
    assert stats["replay_audit"]["rate"] == 1.0 and stats["replay_audit"]["audited"] == stats["successes"] == 2
    audits = [e["audit"] for e in stats["attempt_log"] if e["success"]]
    assert all(a["ok"] for a in audits)
    vouched = [a for a in audits if a["vouched"]]
    assert vouched, audits  # pick_cup D0 backs out of nothing and looks only with empty hands
    assert all(a["max_q_diff"] == 0.0 and a["max_object_diff_m"] == 0.0 for a in vouched)


def test_the_audit_fails_a_demo_that_does_not_replay_and_picks_the_same_attempts_every_time():
    from momagen.executors.attempt import audited, replay_audit
    from momagen.sim_backends import make_backend

    task = load_task("pick_cup")
    demo = load_demo(task.source_demo)
    with make_backend("pybullet", task.robot, backend_config_for(demo)) as backend:  # as it was recorded
        good = replay_audit(backend, task, demo)
        assert good["ok"] and good["reason"] == "" and good["max_object_diff_m"] < 0.01
        cut = replace(demo, actions=demo.actions[: demo.num_steps // 3])  # stops before the cup is placed
        bad = replay_audit(backend, task, cut)
    assert not bad["ok"] and "cup" in bad["reason"]
    picked = [i for i in range(2000) if audited(5, i, 0.1)]
    assert picked == [i for i in range(2000) if audited(5, i, 0.1)] and 150 < len(picked) < 250
    assert picked != [i for i in range(2000) if audited(6, i, 0.1)]
    assert all(audited(5, i, 1.0) for i in range(50)) and not any(audited(5, i, 0.0) for i in range(50))
