"""``python -m momagen.experiment``: the paper's experiment grid, one cell per (task, level, method), resumable.

    python -m momagen.experiment --tasks all|T... --levels D0 D1 D2 --methods all|M... --attempts N --out DIR
        [--workers K] [--seed S] [--attempts-for TASK=N ...] [--results RESULTS_DIR]
        [--executor local|ray [--ray-address auto|HOST:PORT]]

Every cell's attempts are split into at most ``K`` *parts* (disjoint attempt ranges of one seed;
attempt ``i`` is seeded by ``default_rng([seed, i])``, so a cell is the same whatever the split),
and each part is one ``python -m momagen.search`` process; ``K`` processes run at a time, cells in
order, so at most a couple of cells are in progress at once. Layout::

    DIR/<task>/<level>/<method>/stats.json            merged stats of the cell, written last (atomically):
                                                       its presence with ``complete: true`` marks the cell done
    DIR/<task>/<level>/<method>/parts/<a>-<b>/        one search process: attempts a..b, dataset.hdf5 + stats.json
    DIR/<task>/<level>/<method>/parts/<a>-<b>.log     that process's output

Re-running the same command skips finished cells (same seed, at least the requested attempts)
and resumes an unfinished one inside: ``DIR/<task>/<level>/<method>/plan.json`` records the cell's
seed, attempts and parts, finished parts are kept and the others continue with
``momagen.search --resume`` (a cell whose plan does not match, e.g. with more attempts, is
deleted and re-run from scratch). The search processes die with the grid, even on ``kill -9``
(``PR_SET_PDEATHSIG``), so a re-run never works beside an orphaned one. ``--results R`` copies each
finished cell's merged ``stats.json`` to ``R/<task>_<level>_<method>.json`` (no datasets, to commit).
``python -m momagen.report DIR`` (or ``R``) turns the cells into the report.

The merged ``stats.json`` has the keys of ``momagen.search``'s (``time.total_s`` is then the sum of
the parts' process seconds, ``attempt_log`` is sorted by attempt) plus ``complete``,
``requested_attempts``, ``parts`` (``first``, ``count``, ``folder``) and ``time.wall_s``.
``benchmarks/bench_generation.py`` runs its cells through :func:`run_cell`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from momagen.cli import ArgumentParser, die_with_parent, index
from momagen.errors import MomagenError, UnknownNameError
from momagen.io.outdir import claim
from momagen.io.provenance import NOT_RECORDED, combined_commits
from momagen.tamp.config import audit_summary
from momagen.tamp.methods import METHODS
from momagen.tamp.tree import COMPONENTS, FAILURES, PARTS
from momagen.taskspec.levels import LEVELS
from momagen.taskspec.task import available_tasks

POLL_S = 0.1


@dataclass(frozen=True)
class Cell:
    """One cell of the grid: ``attempts`` attempts of ``method`` on ``task`` at ``level``."""

    task: str
    level: str
    method: str
    attempts: int

    @property
    def name(self) -> str:
        return f"{self.task}_{self.level}_{self.method}"

    def folder(self, root: Path) -> Path:
        return Path(root) / self.task / self.level / self.method


@dataclass(frozen=True)
class Part:
    """Attempts ``first`` .. ``first + count - 1`` of a cell, run by one search process."""

    cell: Cell
    first: int
    count: int

    @property
    def label(self) -> str:
        return f"{self.first:04d}-{self.first + self.count - 1:04d}"

    def out(self, root: Path) -> Path:
        return self.cell.folder(root) / "parts" / self.label

    def log(self, root: Path) -> Path:
        return self.cell.folder(root) / "parts" / f"{self.label}.log"


Command = Callable[[Part, int, Path], list[str]]


# ------------------------------------------------------------------ splitting and commands

def split_attempts(attempts: int, pieces: int) -> list[tuple[int, int]]:
    """``attempts`` split into at most ``pieces`` contiguous (first, count) ranges of near-equal size."""
    pieces = max(1, min(pieces, attempts))
    base, extra = divmod(attempts, pieces)
    ranges, first = [], 0
    for k in range(pieces):
        count = base + (1 if k < extra else 0)
        ranges.append((first, count))
        first += count
    return ranges


def parts_of(cell: Cell, pieces: int) -> list[Part]:
    return [Part(cell, first, count) for first, count in split_attempts(cell.attempts, pieces)]


def search_command(part: Part, seed: int, out: Path) -> list[str]:
    """The ``momagen.search`` process of one part: exactly ``count`` attempts, starting at ``first``."""
    c = part.cell
    return [sys.executable, "-m", "momagen.search", "--task", c.task, "--level", c.level, "--method", c.method,
            "--seed", str(seed), "--num-demos", str(part.count), "--max-attempts", str(part.count),
            "--first-attempt", str(part.first), "--out", str(out), "--resume"]


def ray_command(workers: int, address: str | None) -> Command:
    """With ``--executor ray``: each cell is one part, one ``momagen.search`` process whose attempts
    run on ``workers`` Ray actors (of the cluster at ``address``, or of a private Ray instance)."""
    def command(part: Part, seed: int, out: Path) -> list[str]:
        extra = ["--executor", "ray", "--workers", str(workers)]
        return search_command(part, seed, out) + extra + (["--ray-address", address] if address else [])

    return command


# ------------------------------------------------------------------ merging the parts of a cell

def _mean(values: Sequence[float | None]) -> float | None:
    kept = [v for v in values if v is not None and not math.isnan(v)]
    return sum(kept) / len(kept) if kept else None


def merge_stats(parts: Sequence[dict]) -> dict:
    """The parts' ``stats.json`` contents as one cell's, in the schema of ``momagen.search``'s ``stats.json``."""
    if not parts:
        raise ValueError("no parts to merge")
    first = parts[0]
    log = sorted((a for p in parts for a in p.get("attempt_log", [])), key=lambda a: a["attempt"])
    attempts = sum(p["attempts"] for p in parts)
    successes = sum(p["successes"] for p in parts)
    per_demo = [v for p in parts for v in p["visibility_nav"]["per_demo"]]
    failures = Counter({k: 0 for k in FAILURES})
    by_component = Counter({k: 0.0 for k in COMPONENTS})
    by_part = Counter({k: 0.0 for k in PARTS})
    for p in parts:
        failures.update(p["failures"])
        by_component.update(p["time"]["by_component"])
        by_part.update(p["time"].get("by_part", {}))
    total_s = sum(p["time"]["total_s"] for p in parts)
    modes = {p.get("grasp_mode") for p in parts}
    if len(modes) > 1:
        raise ValueError(f"the parts of one cell were made with different grasp modes: {sorted(map(str, modes))}")
    return {"task": first["task"], "level": first["level"], "method": first["method"], "backend": first.get("backend"),
            "renderer": first.get("renderer"), "grasp_mode": first.get("grasp_mode"),
            "commit": combined_commits([p.get("commit", NOT_RECORDED) for p in parts]), "seed": first["seed"],
            "attempts": attempts, "successes": successes,
            "success_rate": successes / attempts if attempts else 0.0,
            "visibility_nav": {"mean": _mean(per_demo), "per_demo": per_demo},
            "failures": dict(failures), "replay_audit": audit_summary(log, first.get("replay_audit", {}).get("rate")),
            "time": {"total_s": round(total_s, 2), "per_success_s": round(total_s / successes, 2) if successes else None,
                     "by_component": {k: round(v, 3) for k, v in by_component.items()},
                     "by_part": {k: round(v, 3) for k, v in by_part.items()}},
            "attempt_log": log}


def cell_summary(stats: dict) -> dict:
    """One line per cell (the benchmark's JSON): rates rounded, ``s_per_success`` in process seconds."""
    vis = stats["visibility_nav"]["mean"]
    return {"task": stats["task"], "level": stats["level"], "method": stats["method"], "attempts": stats["attempts"],
            "success_rate": round(stats["success_rate"], 4),
            "visibility_nav": round(vis, 4) if vis is not None else None,
            "s_per_success": stats["time"]["per_success_s"], "successes": stats["successes"],
            "wall_s": stats["time"].get("wall_s"), "workers": len(stats.get("parts", [])) or None,
            "seed": stats["seed"], "failures": stats["failures"], "by_component_s": stats["time"]["by_component"],
            **per_success_parts(stats)}


def per_success_parts(stats: dict) -> dict:
    """``s_per_success_by_part``: the attempts' time (process seconds) per successful demo in
    :data:`~momagen.tamp.tree.PARTS`, and ``total_over_kept``: all of it over the kept simulated pass
    (1.0 would be a generator that spends nothing beyond simulating the demos it keeps)."""
    parts, successes = stats["time"].get("by_part"), stats["successes"]
    if not parts or not successes:
        return {"s_per_success_by_part": None, "total_over_kept": None}
    kept = parts.get("simulation_kept", 0.0)
    return {"s_per_success_by_part": {k: round(v / successes, 3) for k, v in parts.items()},
            "total_over_kept": round(sum(parts.values()) / kept, 2) if kept > 0 else None}


def write_json_atomic(path: Path, data: dict) -> None:
    """Write ``data`` to ``path`` so that readers see either the old file or the whole new one."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def finished_stats(cell: Cell, root: Path) -> dict | None:
    """The merged stats of ``cell`` under ``root`` if it is complete with at least the requested attempts."""
    path = cell.folder(root) / "stats.json"
    try:
        stats = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    same = (stats.get("task"), stats.get("level"), stats.get("method")) == (cell.task, cell.level, cell.method)
    return stats if same and stats.get("complete") is True and stats.get("attempts", 0) >= cell.attempts else None


# ------------------------------------------------------------------ running parts as local processes

def _launch(part: Part, root: Path, seed: int, command: Command) -> tuple[subprocess.Popen, IO[str]]:
    """Start one part's process, its output going to the part's log file (appended: a resumed part
    keeps the log of its earlier sessions)."""
    log = part.log(root).open("a")
    proc = subprocess.Popen(command(part, seed, part.out(root)), stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, preexec_fn=die_with_parent)
    return proc, log


def _wait_any(running: dict[subprocess.Popen, Part]) -> subprocess.Popen:
    while True:
        for proc in running:
            if proc.poll() is not None:
                return proc
        time.sleep(POLL_S)


def _part_result(part: Part, root: Path, returncode: int) -> dict | str:
    """The part's stats, or why it failed (exit code and the end of its log)."""
    stats_path = part.out(root) / "stats.json"
    why = f"exited with {returncode}"
    if returncode == 0 and stats_path.is_file():
        stats = json.loads(stats_path.read_text())
        if stats["attempts"] == part.count:
            return stats
        why = f"ran {stats['attempts']} of {part.count} attempts"
    tail = part.log(root).read_text()[-2000:] if part.log(root).is_file() else ""
    return f"attempts {part.label} {why} (log {part.log(root)}):\n{tail}"


def _finish_cell(cell: Cell, root: Path, parts: list[Part], stats: list[dict], seed: int, wall_s: float) -> dict:
    merged = merge_stats(stats) | {"seed": seed, "complete": True, "requested_attempts": cell.attempts,
                                   "parts": [{"first": p.first, "count": p.count, "folder": f"parts/{p.label}"}
                                             for p in parts]}
    merged["time"]["wall_s"] = round(wall_s, 1)
    write_json_atomic(cell.folder(root) / "stats.json", merged)
    return merged


def saved_plan(cell: Cell, root: Path, seed: int) -> list[Part] | None:
    """The parts of an unfinished run of ``cell`` (its ``plan.json``) if it was planned with this seed
    and number of attempts, else None."""
    try:
        plan = json.loads((cell.folder(root) / "plan.json").read_text())
        if plan["seed"] != seed or plan["attempts"] != cell.attempts:
            return None
        parts = [Part(cell, int(first), int(count)) for first, count in plan["parts"]]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return parts if sum(p.count for p in parts) == cell.attempts else None


def finished_part(part: Part, root: Path, seed: int) -> dict | None:
    """The stats of a part that ran all its attempts in an earlier session, else None."""
    try:
        stats = json.loads((part.out(root) / "stats.json").read_text())
    except (OSError, ValueError):
        return None
    return stats if stats.get("seed") == seed and stats.get("attempts") == part.count else None


def _start_cell(cell: Cell, root: Path, parts: list[Part], seed: int) -> None:
    """Clear the cell's folder and record its plan (a cell whose plan is kept is not cleared)."""
    shutil.rmtree(cell.folder(root), ignore_errors=True)
    (cell.folder(root) / "parts").mkdir(parents=True)
    write_json_atomic(cell.folder(root) / "plan.json", {"seed": seed, "attempts": cell.attempts,
                                                        "parts": [[p.first, p.count] for p in parts]})


def run_cells(cells: Sequence[Cell], root: Path, workers: int, seed: int,
              command: Command = search_command) -> Iterator[tuple[Cell, dict | str]]:
    """Run ``cells``, ``workers`` processes at a time; yield ``(cell, merged stats)`` as each cell
    completes, or ``(cell, error text)`` when one of its processes failed (the cell is then left
    incomplete). A cell with a matching ``plan.json`` resumes (finished parts are kept, the others
    continue); any other cell's folder is cleared when its first part starts. Stopping the
    iteration (or Ctrl-C) terminates the running processes."""
    plan = {}
    done: dict[Cell, dict[int, dict]] = {cell: {} for cell in cells}
    started: dict[Cell, float] = {}
    for cell in cells:
        kept = saved_plan(cell, root, seed)
        plan[cell] = kept or parts_of(cell, workers)
        if kept is not None:
            started[cell] = time.perf_counter()
            done[cell] = {p.first: stats for p in kept if (stats := finished_part(p, root, seed)) is not None}
    pending = deque(p for cell in cells for p in plan[cell] if p.first not in done[cell])
    running: dict[subprocess.Popen, tuple[Part, IO[str]]] = {}
    failed: set[Cell] = set()
    try:
        for cell in cells:
            if done[cell] and len(done[cell]) == len(plan[cell]):  # every part had finished: only the merge was left
                yield cell, _finish_cell(cell, root, plan[cell], [done[cell][f] for f in sorted(done[cell])], seed, 0.0)
        while pending or running:
            while pending and len(running) < workers:
                part = pending.popleft()
                if part.cell in failed:
                    continue
                if part.cell not in started:
                    _start_cell(part.cell, root, plan[part.cell], seed)
                    started[part.cell] = time.perf_counter()
                proc, log = _launch(part, root, seed, command)
                running[proc] = (part, log)
            if not running:
                continue
            proc = _wait_any({p: part for p, (part, _) in running.items()})
            part, log = running.pop(proc)
            log.close()
            if part.cell in failed:
                continue
            result = _part_result(part, root, proc.returncode)
            if isinstance(result, str):
                failed.add(part.cell)
                yield part.cell, result
                continue
            done[part.cell][part.first] = result
            if len(done[part.cell]) == len(plan[part.cell]):
                wall = time.perf_counter() - started[part.cell]
                stats = [done[part.cell][first] for first in sorted(done[part.cell])]
                yield part.cell, _finish_cell(part.cell, root, plan[part.cell], stats, seed, wall)
    finally:
        for proc, (_, log) in running.items():
            proc.terminate()
            proc.wait()
            log.close()


def run_cell(cell: Cell, root: Path, workers: int, seed: int, command: Command = search_command) -> dict:
    """Run one cell under ``root`` from scratch on ``workers`` processes; its merged stats. A failing
    process raises ``RuntimeError`` with the end of its log."""
    for _, result in run_cells([cell], root, workers, seed, command):
        if isinstance(result, str):
            raise RuntimeError(f"{cell.task} {cell.level} {cell.method}: {result}")
        return result
    raise RuntimeError(f"{cell.name}: no result")


# ------------------------------------------------------------------ the grid

def copy_results(cell: Cell, root: Path, results: Path) -> Path:
    """Copy a finished cell's merged stats to ``results/<task>_<level>_<method>.json``."""
    results.mkdir(parents=True, exist_ok=True)
    target = results / f"{cell.name}.json"
    tmp = target.with_name(target.name + ".tmp")
    shutil.copyfile(cell.folder(root) / "stats.json", tmp)
    os.replace(tmp, target)
    return target


def progress_line(index: int, total: int, cell: Cell, result: dict | str, skipped: bool = False) -> str:
    head = f"[{index}/{total}] {cell.task} {cell.level} {cell.method}:"
    if isinstance(result, str):
        return f"{head} FAILED, {result.splitlines()[0]}"
    s = cell_summary(result)
    vis = "–" if s["visibility_nav"] is None else f"{s['visibility_nav']:.2f}"
    per = "–" if s["s_per_success"] is None else f"{s['s_per_success']:.1f}"
    line = (f"{head} {s['successes']}/{s['attempts']} successful ({s['success_rate']:.2f}), visibility {vis}, "
            f"{per} process-s per success")
    return f"{line}, done earlier: skipped" if skipped else f"{line}, {s['wall_s']:.0f} s wall"


def check_seed(cell: Cell, root: Path, seed: int) -> None:
    """A cell folder finished with another seed belongs to another experiment: refuse to mix them."""
    for path, done_key in ((cell.folder(root) / "stats.json", "complete"), (cell.folder(root) / "plan.json", None)):
        try:
            stats = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if (done_key is None or stats.get(done_key)) and stats.get("seed") != seed:
            raise MomagenError(f"{path} was run with --seed {stats.get('seed')}, not {seed}; use the same --seed to "
                               f"resume this grid or choose another --out")


def run_grid(cells: Sequence[Cell], root: Path, workers: int, seed: int, results: Path | None = None,
             command: Command = search_command, echo: Callable[[str], None] = print) -> list[Cell]:
    """Run every unfinished cell of ``cells`` under ``root`` (finished ones are skipped), print one
    progress line per cell, copy finished cells' stats to ``results``; returns the cells that failed."""
    for cell in cells:
        check_seed(cell, root, seed)
    finished = {cell: stats for cell in cells if (stats := finished_stats(cell, root)) is not None}
    todo = [cell for cell in cells if cell not in finished]
    attempts = sum(c.attempts for c in todo)
    echo(f"grid: {len(cells)} cells, {len(finished)} done earlier, {len(todo)} to run ({attempts} attempts) "
         f"on {workers} processes -> {root}")
    count = 0
    for cell, stats in finished.items():
        count += 1
        echo(progress_line(count, len(cells), cell, stats, skipped=True))
        if results is not None:
            copy_results(cell, root, results)
    failed = []
    with closing(run_cells(todo, root, workers, seed, command)) as finishing:
        for cell, result in finishing:
            count += 1
            echo(progress_line(count, len(cells), cell, result))
            if isinstance(result, str):
                failed.append(cell)
                echo(result)
            elif results is not None:
                copy_results(cell, root, results)
    return failed


# ------------------------------------------------------------------ command line

def choose(names: Sequence[str], valid: Sequence[str], kind: str) -> list[str]:
    """``names`` checked against ``valid`` (``all`` = every valid name), in order, without repeats."""
    if list(names) == ["all"]:
        return list(valid)
    for name in names:
        if name not in valid:
            raise UnknownNameError(kind, name, valid)
    return list(dict.fromkeys(names))


def parse_attempts_for(items: Sequence[str], tasks: Sequence[str]) -> dict[str, int]:
    """``TASK=N`` overrides of the attempts per cell for some of the chosen ``tasks``."""
    out = {}
    for item in items:
        task, sep, n = item.partition("=")
        if not sep or not n.strip().isdigit() or int(n) < 1:
            raise MomagenError(f"--attempts-for takes TASK=N with N a positive integer, e.g. put_dishes_away=15; "
                               f"got '{item}'")
        if task not in tasks:
            raise UnknownNameError("task", task, tasks)
        out[task] = int(n)
    return out


def grid_cells(tasks: Sequence[str], levels: Sequence[str], methods: Sequence[str], attempts: int,
               attempts_for: dict[str, int]) -> list[Cell]:
    return [Cell(t, lv, m, attempts_for.get(t, attempts)) for t in tasks for lv in levels for m in methods]


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = ArgumentParser(prog="python -m momagen.experiment", description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["all"], help="task names or 'all' (default)")
    parser.add_argument("--levels", nargs="+", default=list(LEVELS), help="levels or 'all' (default D0 D1 D2)")
    parser.add_argument("--methods", nargs="+", default=["all"], help="method names or 'all' (default: every registered)")
    parser.add_argument("--attempts", type=int, default=30, help="attempts per cell (default 30)")
    parser.add_argument("--attempts-for", nargs="+", default=[], metavar="TASK=N", help="attempts per cell for a task")
    parser.add_argument("--out", type=Path, required=True, help="the grid's folder (resumed if it exists)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes at a time (default: cores)")
    parser.add_argument("--seed", type=index, default=0)
    parser.add_argument("--executor", choices=("local", "ray"), default="local",
                        help="local: --workers search processes at a time; ray: one search per cell, its attempts "
                             "on --workers Ray actors")
    parser.add_argument("--ray-address", default=None, metavar="auto|HOST:PORT",
                        help="with --executor ray: the cluster (default: a private Ray instance per cell)")
    parser.add_argument("--results", type=Path, default=None,
                        help="copy each finished cell's stats.json to RESULTS/<task>_<level>_<method>.json")
    return parser.parse_args(argv)


def cells_from_args(args: argparse.Namespace) -> list[Cell]:
    """The grid of the command line; unknown names and bad numbers are user errors."""
    tasks = choose(args.tasks, available_tasks(), "task")
    levels = choose(args.levels, LEVELS, "level")
    methods = choose(args.methods, list(METHODS), "method")
    if args.attempts < 1:
        raise MomagenError(f"--attempts must be at least 1, got {args.attempts}")
    if args.workers < 1:
        raise MomagenError(f"--workers must be at least 1, got {args.workers}")
    return grid_cells(tasks, levels, methods, args.attempts, parse_attempts_for(args.attempts_for, tasks))


def lock(root: Path):
    """An exclusive lock on ``root`` (released at exit): two grids writing one folder would mix cells."""
    return claim(root, "momagen.experiment", resume=True)


def stop_on_sigterm() -> None:
    """SIGTERM stops the grid like Ctrl-C: the running search processes are terminated, finished cells stay."""
    def on_term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    cells = cells_from_args(args)
    if args.ray_address is not None and args.executor != "ray":
        raise MomagenError("--ray-address needs --executor ray")
    stop_on_sigterm()
    handle = lock(args.out)
    try:
        if args.executor == "ray":
            failed = run_grid(cells, args.out, 1, args.seed, args.results,
                              command=ray_command(args.workers, args.ray_address))
        else:
            failed = run_grid(cells, args.out, args.workers, args.seed, args.results)
    finally:
        handle.close()
    if failed:
        print(f"{len(failed)} cells failed ({', '.join(c.name for c in failed)}); re-run the command to retry them",
              file=sys.stderr)
        return 1
    print(f"grid complete: {args.out}" + (f", stats copied to {args.results}" if args.results else ""))
    return 0
