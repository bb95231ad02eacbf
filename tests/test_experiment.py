"""`python -m momagen.experiment`: splitting and merging cells, a real small grid, resuming, errors.

One real grid (pick_cup D0, momagen and momagen_no_vis, 2 attempts each on 2 processes, about 25 s)
is shared with tests/test_report.py through :func:`small_grid`; the scheduling tests use a fake
worker that writes a part's stats.json at once.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from momagen.errors import MomagenError, UnknownNameError
from momagen.evaluation.experiment import (
    Cell,
    Part,
    cell_summary,
    cells_from_args,
    finished_stats,
    merge_stats,
    parse_args,
    run_grid,
    split_attempts,
)
from momagen.tamp.tree import COMPONENTS, FAILURES

GRID_METHODS = ("momagen", "momagen_no_vis")
GRID_ATTEMPTS = 2


def small_grid(base: Path) -> tuple[Path, Path]:
    """The shared real grid under ``base`` (run once per session: a second call finds it finished)."""
    root, results = base / "small_grid", base / "small_grid_results"
    cells = [Cell("pick_cup", "D0", m, GRID_ATTEMPTS) for m in GRID_METHODS]
    if any(finished_stats(c, root) is None for c in cells):
        proc = subprocess.run([sys.executable, "-m", "momagen.experiment", "--tasks", "pick_cup", "--levels", "D0",
                               "--methods", *GRID_METHODS, "--attempts", str(GRID_ATTEMPTS), "--workers", "2",
                               "--out", str(root), "--results", str(results)], capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
        (base / "small_grid_stdout.txt").write_text(proc.stdout)
    return root, results


@pytest.fixture(scope="session")
def grid(tmp_path_factory) -> tuple[Path, Path]:
    return small_grid(tmp_path_factory.getbasetemp())


# ------------------------------------------------------------------ fake parts

def part_stats(cell: Cell, first: int, count: int, seed: int = 0) -> dict:
    """A part's stats.json as momagen.search writes it: even attempts succeed, odd ones fail at arm IK."""
    log = [{"attempt": i, "success": i % 2 == 0, "failure": None if i % 2 == 0 else "arm_ik",
            "phase": None if i % 2 == 0 else 0, "reason": "", "steps": 10,
            "visibility_nav": 0.5 + 0.01 * i if i % 2 == 0 else None,
            "seconds": dict.fromkeys(COMPONENTS, 0.5)} for i in range(first, first + count)]
    ok = [a for a in log if a["success"]]
    failures = dict.fromkeys(FAILURES, 0) | {"arm_ik": count - len(ok)}
    return {"task": cell.task, "level": cell.level, "method": cell.method, "backend": "pybullet", "seed": seed,
            "attempts": count, "successes": len(ok), "success_rate": len(ok) / count,
            "visibility_nav": {"mean": None, "per_demo": [a["visibility_nav"] for a in ok]}, "failures": failures,
            "time": {"total_s": 3.0 * count, "per_success_s": None, "by_component": dict.fromkeys(COMPONENTS, 0.5 * count)},
            "attempt_log": log}


class FakeSearch:
    """A command that writes the part's stats at once (or exits 1), recording every launch."""

    def __init__(self, fail: bool = False) -> None:
        self.launched: list[Part] = []
        self.fail = fail

    def __call__(self, part: Part, seed: int, out: Path) -> list[str]:
        self.launched.append(part)
        if self.fail:
            return [sys.executable, "-c", "import sys; print('planner exploded'); sys.exit(1)"]
        code = "import pathlib, sys; p = pathlib.Path(sys.argv[2]); p.mkdir(parents=True); (p / 'stats.json').write_text(sys.argv[1])"
        return [sys.executable, "-c", code, json.dumps(part_stats(part.cell, part.first, part.count, seed)), str(out)]


def run_quiet(cells, root, command, workers=2, seed=0, results=None) -> tuple[list[Cell], list[str]]:
    lines: list[str] = []
    failed = run_grid(cells, root, workers, seed, results, command=command, echo=lines.append)
    return failed, lines


# ------------------------------------------------------------------ pure pieces

@pytest.mark.parametrize("attempts, pieces", [(30, 2), (7, 3), (2, 8), (1, 1), (15, 4)])
def test_split_attempts_covers_every_attempt_once(attempts, pieces):
    ranges = split_attempts(attempts, pieces)
    covered = [i for first, n in ranges for i in range(first, first + n)]
    assert covered == list(range(attempts))
    assert len(ranges) == min(pieces, attempts) and max(n for _, n in ranges) - min(n for _, n in ranges) <= 1


def test_merge_stats_sums_parts_and_sorts_the_log():
    cell = Cell("pick_cup", "D0", "momagen", 5)
    merged = merge_stats([part_stats(cell, 3, 2), part_stats(cell, 0, 3)])
    assert merged["attempts"] == 5 and merged["successes"] == 3 and merged["success_rate"] == pytest.approx(0.6)
    assert [a["attempt"] for a in merged["attempt_log"]] == [0, 1, 2, 3, 4]
    assert merged["failures"]["arm_ik"] == 2 and set(merged["failures"]) == set(FAILURES)
    assert merged["time"]["total_s"] == pytest.approx(15.0) and merged["time"]["per_success_s"] == pytest.approx(5.0)
    assert merged["time"]["by_component"]["simulation"] == pytest.approx(2.5)
    assert merged["visibility_nav"]["mean"] == pytest.approx((0.54 + 0.50 + 0.52) / 3)


# ------------------------------------------------------------------ the real grid

def test_grid_writes_merged_stats_datasets_and_results(grid, tmp_path_factory):
    root, results = grid
    for method in GRID_METHODS:
        folder = root / "pick_cup" / "D0" / method
        stats = json.loads((folder / "stats.json").read_text())
        assert stats["complete"] and stats["renderer"] == "pybullet_tiny"
        assert stats["attempts"] == GRID_ATTEMPTS and stats["requested_attempts"] == GRID_ATTEMPTS
        assert [a["attempt"] for a in stats["attempt_log"]] == [0, 1]
        assert len(stats["parts"]) == 2 and all((folder / p["folder"] / "dataset.hdf5").is_file() for p in stats["parts"])
        assert json.loads((results / f"pick_cup_D0_{method}.json").read_text()) == stats
        summary = cell_summary(stats)
        assert set(summary) >= {"task", "level", "method", "attempts", "success_rate", "visibility_nav", "s_per_success"}
    out = (tmp_path_factory.getbasetemp() / "small_grid_stdout.txt").read_text()
    assert "[1/2] pick_cup D0 momagen:" in out and "[2/2] pick_cup D0 momagen_no_vis:" in out


def test_resumed_grid_does_not_redo_finished_cells(grid):
    root, _ = grid
    paths = [root / "pick_cup" / "D0" / m / "stats.json" for m in GRID_METHODS]
    before = [(p.stat().st_mtime_ns, p.read_text()) for p in paths]
    cells = [Cell("pick_cup", "D0", m, GRID_ATTEMPTS) for m in GRID_METHODS]
    search = FakeSearch()
    failed, lines = run_quiet(cells, root, search)
    assert not failed and search.launched == []
    assert sum("done earlier: skipped" in line for line in lines) == 2
    assert [(p.stat().st_mtime_ns, p.read_text()) for p in paths] == before
    # fewer attempts than were run is done too
    failed, _ = run_quiet([Cell("pick_cup", "D0", "momagen", 1)], root, search)
    assert not failed and search.launched == []


# ------------------------------------------------------------------ scheduling with a fake search

def test_unfinished_cell_is_redone_from_scratch_and_finished_one_kept(tmp_path):
    done, unfinished = Cell("pick_cup", "D0", "momagen", 3), Cell("pick_cup", "D1", "momagen", 3)
    search = FakeSearch()
    assert run_quiet([done], tmp_path, search)[0] == []
    kept = (done.folder(tmp_path) / "stats.json").read_text()
    partial = unfinished.folder(tmp_path) / "parts" / "0000-0000"
    partial.mkdir(parents=True)
    (partial / "stats.json").write_text(json.dumps(part_stats(unfinished, 0, 1)))  # killed after one attempt
    search = FakeSearch()
    failed, lines = run_quiet([done, unfinished], tmp_path, search, results=tmp_path / "results")
    assert not failed
    assert {p.cell for p in search.launched} == {unfinished} and sum(p.count for p in search.launched) == 3
    assert not partial.exists() and (done.folder(tmp_path) / "stats.json").read_text() == kept
    stats = finished_stats(unfinished, tmp_path)
    assert stats is not None and stats["attempts"] == 3 and [a["attempt"] for a in stats["attempt_log"]] == [0, 1, 2]
    assert sorted(p.name for p in (tmp_path / "results").iterdir()) == ["pick_cup_D0_momagen.json", "pick_cup_D1_momagen.json"]
    assert lines[0].startswith("grid: 2 cells, 1 done earlier, 1 to run (3 attempts)")


def test_more_attempts_than_were_run_redo_the_cell(tmp_path):
    search = FakeSearch()
    run_quiet([Cell("pick_cup", "D0", "momagen", 2)], tmp_path, search)
    search = FakeSearch()
    run_quiet([Cell("pick_cup", "D0", "momagen", 4)], tmp_path, search)
    assert sum(p.count for p in search.launched) == 4
    assert finished_stats(Cell("pick_cup", "D0", "momagen", 4), tmp_path)["attempts"] == 4


def test_failing_worker_leaves_the_cell_unfinished(tmp_path):
    cell = Cell("pick_cup", "D0", "momagen", 2)
    failed, lines = run_quiet([cell], tmp_path, FakeSearch(fail=True))
    assert failed == [cell] and finished_stats(cell, tmp_path) is None
    assert any("FAILED" in line for line in lines) and any("planner exploded" in line for line in lines)


def test_another_seed_is_refused(tmp_path):
    run_quiet([Cell("pick_cup", "D0", "momagen", 2)], tmp_path, FakeSearch(), seed=0)
    with pytest.raises(MomagenError, match="--seed 0, not 1"):
        run_quiet([Cell("pick_cup", "D0", "momagen", 2)], tmp_path, FakeSearch(), seed=1)


# ------------------------------------------------------------------ arguments

def test_all_expands_to_every_task_level_and_method(tmp_path):
    from momagen.tamp.methods import METHODS
    from momagen.taskspec.levels import LEVELS
    from momagen.taskspec.task import available_tasks

    cells = cells_from_args(parse_args(["--out", str(tmp_path), "--attempts", "30", "--attempts-for", "put_dishes_away=15"]))
    assert len(cells) == len(available_tasks()) * len(LEVELS) * len(METHODS)
    assert {c.attempts for c in cells if c.task == "put_dishes_away"} == {15}
    assert {c.attempts for c in cells if c.task == "pick_cup"} == {30}


@pytest.mark.parametrize("args, error, words", [
    (["--tasks", "make_tea"], UnknownNameError, "valid tasks are"),
    (["--levels", "D5"], UnknownNameError, "valid levels are: D0, D1, D2"),
    (["--methods", "magic"], UnknownNameError, "momagen_no_vis"),
    (["--attempts-for", "pick_cup=x"], MomagenError, "TASK=N"),
    (["--tasks", "pick_cup", "--attempts-for", "tidy_table=3"], UnknownNameError, "unknown task 'tidy_table'"),
    (["--attempts", "0"], MomagenError, "at least 1"),
])
def test_bad_arguments_are_user_errors(tmp_path, args, error, words):
    with pytest.raises(error, match=words):
        cells_from_args(parse_args(["--out", str(tmp_path), *args]))


def test_bad_arguments_on_the_command_line_give_one_paragraph(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "momagen.experiment", "--levels", "D5", "--out", str(tmp_path / "g")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "valid levels are: D0, D1, D2" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "g").exists()
