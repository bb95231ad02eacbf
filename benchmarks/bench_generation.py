"""Generation success, navigation visibility and time per success, per (task, level, method) cell.

    python benchmarks/bench_generation.py --tasks pick_cup tidy_table --levels D0 D1 D2 --attempts 30
        [--methods momagen] [--workers 2] [--seed 0] [--results results/generation]

Each cell's attempts are split across ``--workers`` processes of ``python -m momagen.search``
(disjoint attempt indices of one seed, so the cell is the same whatever the worker count). Prints
a JSON list of cells ``{task, level, method, attempts, success_rate, visibility_nav,
s_per_success}`` where ``s_per_success`` is process seconds (one core each) per successful demo,
and writes each cell's merged stats to ``--results/<task>_<level>_<method>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def run_cell(task: str, level: str, method: str, attempts: int, workers: int, seed: int) -> dict:
    workers = max(1, min(workers, attempts))
    shares = [len(a) for a in np.array_split(np.arange(attempts), workers)]
    starts = np.cumsum([0] + shares[:-1])
    with tempfile.TemporaryDirectory(prefix="bench_gen_") as tmp:
        procs = []
        t0 = time.perf_counter()
        for k, (first, n) in enumerate(zip(starts, shares)):
            out = Path(tmp) / f"w{k}"
            cmd = [sys.executable, "-m", "momagen.search", "--task", task, "--level", level, "--method", method,
                   "--seed", str(seed), "--num-demos", str(n), "--max-attempts", str(n), "--first-attempt", str(first),
                   "--out", str(out)]
            procs.append((subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True), out))
        stats = []
        for proc, out in procs:
            _, err = proc.communicate()
            if proc.returncode != 0:
                raise RuntimeError(f"{task} {level} {method}: worker failed:\n{err[-2000:]}")
            stats.append(json.loads((out / "stats.json").read_text()))
        wall = time.perf_counter() - t0
    total_attempts = sum(s["attempts"] for s in stats)
    successes = sum(s["successes"] for s in stats)
    vis = [v for s in stats for v in s["visibility_nav"]["per_demo"]]
    process_s = sum(s["time"]["total_s"] for s in stats)
    failures: dict[str, int] = {}
    by_component: dict[str, float] = {}
    for s in stats:
        for k, v in s["failures"].items():
            failures[k] = failures.get(k, 0) + v
        for k, v in s["time"]["by_component"].items():
            by_component[k] = round(by_component.get(k, 0.0) + v, 3)
    return {"task": task, "level": level, "method": method, "attempts": total_attempts,
            "success_rate": round(successes / total_attempts, 4) if total_attempts else 0.0,
            "visibility_nav": round(float(np.mean(vis)), 4) if vis else None,
            "s_per_success": round(process_s / successes, 2) if successes else None,
            "successes": successes, "wall_s": round(wall, 1), "workers": len(procs), "seed": seed,
            "failures": failures, "by_component_s": by_component}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", required=True)
    parser.add_argument("--levels", nargs="+", default=["D0"])
    parser.add_argument("--methods", nargs="+", default=["momagen"])
    parser.add_argument("--attempts", type=int, default=30)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--results", type=Path, default=Path("results/generation"))
    args = parser.parse_args()
    args.results.mkdir(parents=True, exist_ok=True)
    cells = []
    for task in args.tasks:
        for level in args.levels:
            for method in args.methods:
                cell = run_cell(task, level, method, args.attempts, args.workers, args.seed)
                (args.results / f"{task}_{level}_{method}.json").write_text(json.dumps(cell, indent=2))
                cells.append(cell)
                print(json.dumps(cell), file=sys.stderr)
    print(json.dumps([{k: c[k] for k in ("task", "level", "method", "attempts", "success_rate", "visibility_nav",
                                         "s_per_success")} for c in cells]))


if __name__ == "__main__":
    main()
