"""Generation throughput of the executors on pick_cup D0: demos per hour at 1 and 2 workers.

    python benchmarks/bench_scaling.py [--attempts N] [--seed S] [--ray-address auto|HOST:PORT]

For each executor (``local``: in this process for 1 worker, local processes for 2; ``ray``: Ray
actors, a private Ray instance unless ``--ray-address``) it first starts the workers and runs one
warm-up attempt per worker (process start, imports and backend creation are not generation), then
times attempts ``0 .. N-1`` of the seed from the first submission to the last outcome, as
``momagen.search`` consumes them. Prints one JSON object: per executor and worker count the
seconds, successes and demos per hour; per executor the scaling efficiency (2-worker rate over
twice the 1-worker rate); and Ray's overhead per attempt in ms (Ray with 1 worker against the
in-process executor, over the same attempts). The figures depend on what else the machine runs:
each worker is one busy core.
"""

from __future__ import annotations

import argparse
import json
import time

from momagen.executors.attempt import AttemptRunner, RunSpec
from momagen.executors.local import InProcessExecutor, ProcessPoolAttempts
from momagen.tamp.config import GenerationConfig
from momagen.taskspec.task import load_task

WARMUP_FIRST = 10_000  # warm-up attempts use indices far from the timed ones


def make(executor: str, workers: int, spec: RunSpec, address: str | None):
    if executor == "ray":
        from momagen.executors.ray_executor import RayAttempts

        return RayAttempts(spec, workers, address)
    if workers == 1:
        task = load_task(spec.task_path)
        return InProcessExecutor(AttemptRunner(task, spec.level, spec.method, spec.backend, spec.seed,
                                               GenerationConfig(**spec.config)))
    return ProcessPoolAttempts(spec, workers)


def measure(executor: str, workers: int, spec: RunSpec, attempts: int, address: str | None) -> dict:
    ex = make(executor, workers, spec, address)
    try:
        list(ex.outcomes(range(WARMUP_FIRST, WARMUP_FIRST + workers)))
        t0 = time.perf_counter()
        outcomes = list(ex.outcomes(range(attempts)))
        wall = time.perf_counter() - t0
    finally:
        ex.close()
    successes = sum(o.result.success for o in outcomes)
    return {"executor": executor, "workers": workers, "attempts": attempts, "successes": successes,
            "wall_s": round(wall, 2), "demos_per_hour": round(successes / wall * 3600, 1),
            "attempts_per_hour": round(attempts / wall * 3600, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--attempts", type=int, default=8)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--ray-address", default=None)
    args = parser.parse_args()
    task = load_task("pick_cup")
    spec = RunSpec.of(task, "D0", "momagen", "pybullet", args.seed, GenerationConfig(), False)
    rows = [measure(ex, w, spec, args.attempts, args.ray_address) for ex in ("local", "ray") for w in (1, 2)]
    by = {(r["executor"], r["workers"]): r for r in rows}
    efficiency = {ex: round(by[(ex, 2)]["attempts_per_hour"] / (2 * by[(ex, 1)]["attempts_per_hour"]), 3)
                  for ex in ("local", "ray")}
    overhead_ms = (by[("ray", 1)]["wall_s"] - by[("local", 1)]["wall_s"]) / args.attempts * 1000
    print(json.dumps({"task": "pick_cup", "level": "D0", "seed": args.seed, "runs": rows,
                      "scaling_efficiency": efficiency, "ray_overhead_per_attempt_ms": round(overhead_ms, 1)},
                     indent=2))


if __name__ == "__main__":
    main()
