"""Generation success, navigation visibility and time per success, per (task, level, method) cell.

    python benchmarks/bench_generation.py --tasks pick_cup tidy_table --levels D0 D1 D2 --attempts 30
        [--methods momagen] [--backend pybullet] [--workers 2] [--seed 0] [--results results/generation]

Each cell's attempts are split across ``--workers`` processes of ``python -m momagen.search``
(disjoint attempt indices of one seed, so the cell is the same whatever the worker count) by
``momagen.experiment.run_cell``, the grid's cell runner. Prints a JSON list of cells ``{task,
level, method, backend, attempts, success_rate, visibility_nav, s_per_success, s_per_success_by_part,
total_over_kept, replay_audit}`` where ``s_per_success`` is process seconds (one core each) per successful demo
(each process's own clock: where the workers share physical cores it includes their contention:
``--workers 1`` gives the one-core figure), ``s_per_success_by_part`` splits the attempts' time
per success into :data:`momagen.tamp.tree.PARTS` (the simulated pass that is kept, simulation on
branches abandoned and in failed attempts, the open-loop replay check, the search's renders, base
and arm planning, collision checks, the rest) and ``total_over_kept`` is the attempts' time over
the kept pass, ``replay_audit`` the audit's rate, re-runs and passes (the config's default:
every demo on PyBullet, a tenth on SAPIEN); writes each cell's summary (those keys plus successes,
wall_s, workers, seed, failures, by_component_s) to ``--results/<task>_<level>_<method>.json``
(``<backend>_<task>_...`` for a backend other than PyBullet).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from momagen.evaluation.experiment import Cell, Part, cell_summary, search_command
from momagen.evaluation.experiment import run_cell as run_experiment_cell


def run_cell(task: str, level: str, method: str, attempts: int, workers: int, seed: int,
             backend: str = "pybullet") -> dict:
    """One cell through :func:`momagen.evaluation.experiment.run_cell` in a temporary folder; its summary line."""
    def command(part: Part, seed: int, out: Path) -> list[str]:
        return search_command(part, seed, out) + ["--backend", backend]

    with tempfile.TemporaryDirectory(prefix="bench_gen_") as tmp:
        stats = run_experiment_cell(Cell(task, level, method, attempts), Path(tmp), workers, seed, command)
    return {"backend": backend, **cell_summary(stats), "replay_audit": stats["replay_audit"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", required=True)
    parser.add_argument("--levels", nargs="+", default=["D0"])
    parser.add_argument("--methods", nargs="+", default=["momagen"])
    parser.add_argument("--attempts", type=int, default=30)
    parser.add_argument("--backend", default="pybullet", help="simulator backend of every cell")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--results", type=Path, default=Path("results/generation"))
    args = parser.parse_args()
    args.results.mkdir(parents=True, exist_ok=True)
    cells = []
    for task in args.tasks:
        for level in args.levels:
            for method in args.methods:
                cell = run_cell(task, level, method, args.attempts, args.workers, args.seed, args.backend)
                prefix = "" if args.backend == "pybullet" else f"{args.backend}_"
                (args.results / f"{prefix}{task}_{level}_{method}.json").write_text(json.dumps(cell, indent=2))
                cells.append(cell)
                print(json.dumps(cell), file=sys.stderr)
    print(json.dumps([{k: c[k] for k in ("task", "level", "method", "backend", "attempts", "success_rate",
                                         "visibility_nav", "s_per_success", "s_per_success_by_part", "total_over_kept",
                                         "replay_audit")}
                      for c in cells]))


if __name__ == "__main__":
    main()
