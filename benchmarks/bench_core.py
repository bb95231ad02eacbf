"""Core timings on one CPU core, printed as one JSON object.

    python benchmarks/bench_core.py [--ik-samples 1000] [--seed 0] [--backend pybullet|sapien|pybullet,sapien|all]
                                    [--backends-only] [--repeats 1] [--tasks pick_cup,tidy_table|all|none]

Keys: ``fk_us`` (one frame, full FK), ``ik_arm_ms_median`` / ``ik_arm_success`` (6-D pose of one
arm, random reachable targets), ``ik_arm_torso_ms_median`` / ``ik_arm_torso_success``,
``collision_check_us`` (whole robot, self + furnished room, collision-free poses),
``physics_ms_per_control_step`` (demo room, robot moving, 30 Hz), ``render_ms_128`` /
``render_ms_256`` (eyes camera, RGB + depth + segmentation, demo room) and
``raycast_us_per_ray`` (batches of 1000 rays into the room); ``physics_ms_per_control_step_gen_60hz``
/ ``_gen_120hz`` with generation's backend settings at the tasks' physics rates;
``physics_ms_per_control_step_<task>``: the task's source demo replayed in its own scene with
generation's settings and the task's (``sim:``: physics rate, grasp mode), the actions of every step
of the demo, grasps included. ``solver``: what the backend's engine solved with at generation's
settings (``SimBackend.solver_settings``). Physics timings are repeated ``--repeats`` times, every
backend and setting timed in turn within one repeat (a loaded machine slows them alike): the key
holds the median over the repeats, ``<key>_min`` the minimum. With several backends every backend
key is prefixed by its name (``sapien.render_ms_128``). Targets (issue 2): single-arm IK median <= 2
ms at >= 0.99 success, collision check <= 50 us, physics <= 1 ms per control step.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from momagen.errors import UnknownNameError  # noqa: E402
from momagen.io.demos import load_demo  # noqa: E402
from momagen.io.replay import scene_for_demo  # noqa: E402
from momagen.planning.collision import CollisionWorld  # noqa: E402
from momagen.planning.kinematics import Kinematics  # noqa: E402
from momagen.planning.motion import joint_ramp  # noqa: E402
from momagen.sim_backends import BackendConfig, available_backends, backend_class, make_backend  # noqa: E402
from momagen.tamp.config import GenerationConfig  # noqa: E402
from momagen.taskspec.task import REPO_TASKS_DIR, load_task  # noqa: E402
from momagen.world.robot import RobotSpec, load_robot  # noqa: E402
from momagen.world.scene import load_scene  # noqa: E402

DEMO_ROOM = Path(__file__).resolve().parents[1] / "momagen" / "scenes" / "demo_room.yaml"


def random_q(spec: RobotSpec, rng: np.random.Generator, groups: tuple[str, ...]) -> np.ndarray:
    """Untucked pose with ``groups`` drawn uniformly in their limits and a random base pose."""
    q = spec.keyframe_q("untucked", (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-np.pi, np.pi)))
    for g in groups:
        lo, hi = spec.limits(spec.joint_groups[g])
        q[spec.group_indices(g)] = rng.uniform(lo, hi)
    return q


def bench_ik(spec: RobotSpec, kin: Kinematics, rng: np.random.Generator, n: int, with_torso: bool) -> tuple[float, float]:
    times, ok = [], 0
    groups = ("torso", "left_arm", "right_arm") if with_torso else ("left_arm", "right_arm")
    for i in range(n):
        side = ("left", "right")[i % 2]
        q_true = random_q(spec, rng, groups)
        target = kin.fk(q_true, spec.arms[side].eef_frame)
        seed = spec.keyframe_q("untucked", tuple(q_true[spec.group_indices("base")]))
        solve = kin.solve_arm_torso if with_torso else kin.solve_arm
        t0 = time.perf_counter()
        result = solve(side, target, seed, rng)
        times.append(time.perf_counter() - t0)
        ok += result.success
    return 1e3 * statistics.median(times), ok / n


def bench_collision(spec: RobotSpec, world: CollisionWorld, rng: np.random.Generator) -> float:
    """Median over collision-free poses spread through the room (a planner's typical query)."""
    poses = []
    while len(poses) < 200:
        q = spec.keyframe_q(("canonical", "untucked")[len(poses) % 2],
                            (rng.uniform(-3, 3), rng.uniform(-2.8, 2.8), rng.uniform(-np.pi, np.pi)))
        q[spec.group_indices("torso")] += rng.normal(0, 0.05, 4)
        if not world.in_collision(q):
            poses.append(q)
    reps = 20
    t0 = time.perf_counter()
    for _ in range(reps):
        for q in poses:
            world.in_collision(q)
    return 1e6 * (time.perf_counter() - t0) / (reps * len(poses))


def physics_cases(spec: RobotSpec, scene, tasks: list[str]) -> dict[str, tuple]:
    """``{key suffix: (BackendConfig overrides, scene, actions, q to start from or None)}``: the robot
    moving in ``scene`` (default settings, and generation's at 60 and 120 Hz), and each task's source
    demo in its own scene with generation's settings and the task's."""
    q1 = spec.keyframe_q("untucked", (0.3, 0.1, 0.2))
    q0 = spec.keyframe_q(scene.robot_keyframe, scene.robot_base_xyyaw)
    ramp = [spec.action_from_q(qq) for qq in joint_ramp(spec, q0, q1, 1.0 / BackendConfig().control_hz, min_steps=150)]
    gen = GenerationConfig().backend_overrides()
    cases: dict[str, tuple] = {"": ({}, scene, ramp, None)}
    cases.update({f"_gen_{hz}hz": ({**gen, "physics_hz": float(hz)}, scene, ramp, None) for hz in (60, 120)})
    for name in tasks:
        task = load_task(name)
        demo = load_demo(task.source_demo, 0)
        cases[f"_{name}"] = (task.backend_config(**gen).to_dict(), scene_for_demo(demo), list(demo.actions),
                             demo.obs.q[0])
    return cases


def time_physics(name: str, spec: RobotSpec, case: tuple) -> float:
    """ms per control step of backend ``name`` stepping the actions of ``case``."""
    overrides, scene, actions, q0 = case
    with make_backend(name, spec, BackendConfig(**overrides)) as backend:
        backend.load_scene(scene)
        if q0 is not None and np.max(np.abs(backend.joint_positions() - q0)) > 1e-6:
            backend.set_robot_q(q0)
        t0 = time.perf_counter()
        for a in actions:
            backend.step(a)
        return 1e3 * (time.perf_counter() - t0) / len(actions)


def bench_physics(names: list[str], spec: RobotSpec, scene, tasks: list[str], repeats: int) -> dict[str, dict]:
    """Physics timings per backend, every backend and case timed in turn within each repeat."""
    cases = physics_cases(spec, scene, tasks)
    times: dict[str, dict[str, list[float]]] = {n: {k: [] for k in cases} for n in names}
    for _ in range(repeats):
        for suffix, case in cases.items():
            for name in names:
                times[name][suffix].append(time_physics(name, spec, case))
    gen = BackendConfig(**GenerationConfig().backend_overrides())
    out: dict[str, dict] = {}
    for name in names:
        out[name] = {"solver": backend_class(name).solver_settings(gen)}
        for suffix, ts in times[name].items():
            out[name][f"physics_ms_per_control_step{suffix}"] = statistics.median(ts)
            if repeats > 1:
                out[name][f"physics_ms_per_control_step{suffix}_min"] = min(ts)
    return out


def bench_sensing(name: str, spec: RobotSpec, scene, rng: np.random.Generator) -> dict[str, float]:
    """Render and ray timings of backend ``name`` in ``scene``."""
    out: dict[str, float] = {}
    with make_backend(name, spec) as backend:
        backend.load_scene(scene)
        for size in (128, 256):
            backend.render(spec.head_camera, size, size)  # first render builds caches
            reps = 20
            t0 = time.perf_counter()
            for _ in range(reps):
                backend.render(spec.head_camera, size, size)
            out[f"render_ms_{size}"] = 1e3 * (time.perf_counter() - t0) / reps
        origins = np.tile([0.0, 0.0, 1.2], (1000, 1))
        dirs = rng.normal(size=(1000, 3))
        ends = origins + 8.0 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        reps = 20
        t0 = time.perf_counter()
        for _ in range(reps):
            backend.ray_cast(origins, ends)
        out["raycast_us_per_ray"] = 1e6 * (time.perf_counter() - t0) / (reps * len(origins))
        out["renderer"] = getattr(backend, "renderer", "pybullet_tiny")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--ik-samples", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--backend", default="pybullet",
                        help="simulator backend(s) to time: a name, a comma-separated list, or 'all'")
    parser.add_argument("--backends-only", action="store_true", help="skip the FK, IK and collision timings")
    parser.add_argument("--repeats", type=int, default=1, help="physics timings: repeats, backends interleaved")
    parser.add_argument("--tasks", default="all",
                        help="source demos to time physics on in their scenes: comma-separated, 'all' or 'none'")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    rng = np.random.default_rng(args.seed)
    spec = load_robot("r1")
    scene = load_scene(DEMO_ROOM)
    kin = Kinematics(spec)
    out: dict[str, float | str] = {}

    if not args.backends_only:
        q = spec.keyframe_q("untucked")
        frame = spec.arms["left"].eef_frame
        n = 20000
        t0 = time.perf_counter()
        for _ in range(n):
            kin.fk(q, frame)
        out["fk_us"] = 1e6 * (time.perf_counter() - t0) / n
        out["ik_arm_ms_median"], out["ik_arm_success"] = bench_ik(spec, kin, rng, args.ik_samples, with_torso=False)
        out["ik_arm_torso_ms_median"], out["ik_arm_torso_success"] = bench_ik(spec, kin, rng, args.ik_samples // 2,
                                                                              True)
        out["collision_check_us"] = bench_collision(spec, CollisionWorld(spec, scene), rng)

    names = available_backends() if args.backend == "all" else args.backend.split(",")
    for name in names:
        if name not in available_backends():
            raise SystemExit(str(UnknownNameError("backend", name, available_backends())))
    tasks = (sorted(p.parent.name for p in REPO_TASKS_DIR.glob("*/task.yaml")) if args.tasks == "all"
             else [] if args.tasks == "none" else args.tasks.split(","))
    per_backend = bench_physics(names, spec, scene, tasks, max(1, args.repeats))
    for name in names:
        per_backend[name].update(bench_sensing(name, spec, scene, rng))
    if len(names) == 1:
        out.update(per_backend[names[0]])
    else:
        out.update({f"{name}.{key}": value for name, timings in per_backend.items() for key, value in timings.items()})
    print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in out.items()}))


if __name__ == "__main__":
    main()
