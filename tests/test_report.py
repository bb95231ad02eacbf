"""`python -m momagen.report`: tables, figures and claims from a real small grid, from copied stats, and from
synthetic stats for the partial-grid and claim logic."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from momagen.errors import MomagenError
from momagen.evaluation.report import (
    FAILS,
    HOLDS,
    MISSING,
    NO_DATA,
    CellData,
    TaskDiversity,
    arrival_steps,
    bootstrap_interval,
    circular_std,
    claim_baselines,
    claim_diversity,
    claim_nav_failures,
    claim_visibility,
    claims,
    convex_area,
    failures_by_step,
    load_cells,
    pca,
    success_table,
    visibility_table,
    write_report,
)
from momagen.tamp.tree import COMPONENTS, FAILURES

sys.path.insert(0, str(Path(__file__).parent))
from test_experiment import small_grid  # noqa: E402  (the one real grid, shared with test_experiment.py)

FIGURES = ("visibility_hist.png", "failures_by_level.png", "failures_by_step.png", "compute_time.png", "compute_share.png")
CSVS = ("cells.csv", "success_rate.csv", "visibility.csv", "failures.csv", "failure_steps.csv", "compute.csv")


@pytest.fixture(scope="session")
def grid(tmp_path_factory) -> tuple[Path, Path]:
    return small_grid(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="module")
def grid_report(grid, tmp_path_factory) -> Path:
    return write_report(grid[0], tmp_path_factory.mktemp("grid_report"))


def make_stats(task: str, level: str, method: str, attempts: int = 10, successes: int = 5,
               visibility: float | None = 0.8, failures: dict[str, int] | None = None, phase: int = 0) -> dict:
    """A cell's merged stats: ``successes`` successful attempts first, then failures of the given classes."""
    failures = failures if failures is not None else {"arm_ik": attempts - successes}
    kinds = [k for k, n in failures.items() for _ in range(n)]
    assert len(kinds) == attempts - successes
    log = [{"attempt": i, "success": i < successes, "failure": None if i < successes else kinds[i - successes],
            "phase": None if i < successes else phase, "reason": "", "steps": 100,
            "visibility_nav": visibility if i < successes else None,
            "seconds": {k: 1.0 + 0.1 * i for k in COMPONENTS}} for i in range(attempts)]
    per_demo = [visibility] * successes if visibility is not None else []
    return {"task": task, "level": level, "method": method, "backend": "pybullet", "seed": 0, "attempts": attempts,
            "successes": successes, "success_rate": successes / attempts,
            "visibility_nav": {"mean": visibility if successes else None, "per_demo": per_demo},
            "failures": dict.fromkeys(FAILURES, 0) | failures,
            "time": {"total_s": 6.0 * attempts, "per_success_s": None, "by_component": dict.fromkeys(COMPONENTS, 1.0)},
            "attempt_log": log, "complete": True}


def cells_of(*stats: dict) -> list[CellData]:
    return [CellData(s) for s in stats]


# ------------------------------------------------------------------ from the real grid

def test_report_from_a_grid_writes_every_file(grid_report):
    out = grid_report
    for name in (*FIGURES, "diversity_pick_cup.png", *CSVS, "diversity.csv", "report.md", "index.html"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    page = (out / "index.html").read_text()
    assert all(f"src='{name}'" in page for name in (*FIGURES, "diversity_pick_cup.png"))
    md = (out / "report.md").read_text()
    # ours with its interval, then the paper's Table 2 value (pick_cup D0: 0.86)
    assert re.search(r"\| D0 \| momagen \| (1\.00|0\.50|0\.00) \[\d\.\d\d, \d\.\d\d\] \| 0\.86 \|", md), md
    assert "## How the data was made" in md and "Grasps: " in md  # the grasp model of every cell is stated
    assert md.count("*not enough data*") + md.count("*holds*") + md.count("*does not hold*") == 4
    rows = (out / "diversity.csv").read_text().splitlines()
    assert rows[0].startswith("task,level,method,demos,") and len(rows) == 1 + len({r.split(",")[2] for r in rows[1:]})


def test_report_from_copied_stats_skips_diversity_with_a_note(grid, grid_report, tmp_path):
    _, results = grid
    out = write_report(results, tmp_path / "report")
    for name in (*FIGURES, *CSVS, "report.md", "index.html"):
        assert (out / name).stat().st_size > 0, name
    assert not list(out.glob("diversity_*.png"))
    md = (out / "report.md").read_text()
    assert "Skipped: no dataset" in md and "No datasets were read" in md
    for name in CSVS[1:]:  # the same numbers; cells.csv differs in its datasets column
        assert (out / name).read_text() == (grid_report / name).read_text(), name


def test_bad_folder_on_the_command_line_gives_one_paragraph(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "momagen.report", str(tmp_path / "nothing")], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2 and "is not a folder" in proc.stderr and "Traceback" not in proc.stderr


# ------------------------------------------------------------------ partial grids from synthetic stats

def test_partial_grid_shows_missing_cells_as_dashes(tmp_path):
    for s in (make_stats("pick_cup", "D0", "momagen"), make_stats("tidy_table", "D0", "momagen_no_vis"),
              make_stats("tidy_table", "D2", "momagen", successes=0, visibility=None,
                         failures={"base_sampling": 6, "arm_ik": 4})):
        (tmp_path / f"{s['task']}_{s['level']}_{s['method']}.json").write_text(json.dumps(s))
    (tmp_path / "bench_line.json").write_text(json.dumps({"task": "pick_cup", "success_rate": 1.0}))
    cells, notes = load_cells(tmp_path)
    assert len(cells) == 3 and any("bench_line.json" in n for n in notes)
    table = success_table(cells)
    assert table.header == ["level", "method", "pick_cup", "pick_cup (paper)", "tidy_table", "tidy_table (paper)"]
    # 5/10 and 0/10 with their 95% Wilson intervals, beside the paper's Table 2
    assert table.rows == [["D0", "momagen", "0.50 [0.24, 0.76]", "0.86", MISSING, "0.80"],
                          ["D0", "momagen_no_vis", MISSING, "0.97", "0.50 [0.24, 0.76]", "0.74"],
                          ["D2", "momagen", MISSING, "0.47", "0.00 [0.00, 0.28]", "0.22"]]
    out = write_report(tmp_path)
    for name in (*FIGURES, *CSVS):
        assert (out / name).stat().st_size > 0, name
    assert "| D2 | momagen | – | 0.94 | – | 0.79 |" in (out / "report.md").read_text()  # visibility without a success


def test_every_table_of_rates_carries_the_papers_numbers_and_intervals(tmp_path):
    cells = [CellData(make_stats("put_dishes_away", "D0", "skillmimicgen", attempts=20, successes=20, visibility=0.7)),
             CellData(make_stats("put_dishes_away", "D1", "skillmimicgen", attempts=20, successes=3, visibility=0.5)),
             CellData(make_stats("put_dishes_away", "D0", "mimicgen", attempts=20, successes=10))]
    success, visibility = success_table(cells), visibility_table(cells)
    for table in (success, visibility):
        assert table.header == ["level", "method", "put_dishes_away", "put_dishes_away (paper)"]
    rows = {(r[0], r[1]): r[2:] for r in success.rows}
    assert rows[("D0", "skillmimicgen")] == ["1.00 [0.84, 1.00]", "0.38"]
    assert rows[("D1", "skillmimicgen")][1] == "0.00"  # the paper's baselines succeed nowhere at D1
    assert rows[("D0", "mimicgen")][1] == MISSING  # the paper has no plain MimicGen row
    vis = {(r[0], r[1]): r[2:] for r in visibility.rows}
    assert vis[("D0", "skillmimicgen")] == ["0.70 [0.70, 0.70]", "0.71"]  # equal values: a point interval
    assert vis[("D1", "skillmimicgen")][1] == MISSING


def test_bootstrap_interval_contains_the_mean_and_is_reproducible():
    values = [1.0, 0.9, 0.2, 0.95, 0.6, 0.8]
    lo, hi = bootstrap_interval(values)
    assert lo < float(np.mean(values)) < hi and (lo, hi) == bootstrap_interval(values)
    assert bootstrap_interval([0.5]) is None


def test_empty_folder_is_a_user_error(tmp_path):
    with pytest.raises(MomagenError, match="no cell stats"):
        load_cells(tmp_path)


def test_failures_per_task_step_use_the_phase_labels():
    steps = failures_by_step(cells_of(make_stats("tidy_table", "D0", "momagen", phase=1),
                                      make_stats("tidy_table", "D1", "momagen", phase=2)))
    assert steps["tidy_table"]["2 left:sink"]["arm_ik"] == 5 and steps["tidy_table"]["end"]["arm_ik"] == 5


# ------------------------------------------------------------------ claims

def test_claim_baselines_zero_at_d1_d2():
    assert claim_baselines(cells_of(make_stats("pick_cup", "D0", "skillmimicgen"))).verdict == NO_DATA
    zero = make_stats("pick_cup", "D1", "skillmimicgen", successes=0, visibility=None)
    assert claim_baselines(cells_of(zero)).verdict == HOLDS
    some = make_stats("pick_cup", "D2", "dexmimicgen", successes=1)
    claim = claim_baselines(cells_of(zero, some))
    assert claim.verdict == FAILS and "pick_cup D2 dexmimicgen 1/10" in claim.evidence


def test_claim_visibility_compares_momagen_with_each_ablation():
    full = make_stats("tidy_table", "D0", "momagen", visibility=0.9)
    lower = make_stats("tidy_table", "D0", "momagen_no_vis", visibility=0.4)
    higher = make_stats("tidy_table", "D0", "momagen_no_soft_vis", visibility=0.95)
    assert claim_visibility(cells_of(full)).verdict == NO_DATA
    assert claim_visibility(cells_of(make_stats("pick_cup", "D0", "momagen"),
                                     make_stats("pick_cup", "D0", "momagen_no_vis"))).verdict == NO_DATA
    assert claim_visibility(cells_of(full, lower)).verdict == HOLDS
    claim = claim_visibility(cells_of(full, lower, higher))
    assert claim.verdict == FAILS and "0.90 vs momagen_no_soft_vis 0.95" in claim.evidence


def test_claim_navigation_failures_rise_at_d2():
    d0 = make_stats("tidy_table", "D0", "momagen", failures={"base_sampling": 1, "arm_ik": 4})
    d2 = make_stats("tidy_table", "D2", "momagen", failures={"base_sampling": 3, "base_plan": 1, "arm_ik": 1})
    assert claim_nav_failures(cells_of(d0)).verdict == NO_DATA
    claim = claim_nav_failures(cells_of(d0, d2))
    assert claim.verdict == HOLDS and "D0 1 of 5 failures (0.20)" in claim.evidence and "D2 4 of 5" in claim.evidence
    assert claim_nav_failures(cells_of(d2 | {"level": "D0"}, d0 | {"level": "D2"})).verdict == FAILS


def test_claim_diversity_compares_base_area_and_joint_variance():
    def numbers(area: float, joints: float, demos: int = 10) -> dict:
        return {"demos": demos, "base_area_m2": area, "heading_spread_deg": 10.0, "joint_var_rad2": joints}

    def div(momagen: dict, skill: dict) -> TaskDiversity:
        return TaskDiversity("tidy_table", {}, np.zeros(16), np.eye(16), np.ones(16) / 16,
                             {("momagen", "D0"): momagen, ("skillmimicgen", "D0"): skill})

    assert claim_diversity([div(numbers(0.5, 2.0), numbers(0.0, 1.0))], True).verdict == HOLDS
    claim = claim_diversity([div(numbers(0.5, 0.5), numbers(0.0, 1.0))], True)
    assert claim.verdict == FAILS and "Not on tidy_table" in claim.evidence
    assert claim_diversity([div(numbers(float("nan"), 2.0, 2), numbers(0.0, 1.0))], True).verdict == NO_DATA


def test_claims_without_datasets_say_so():
    verdicts = [c.verdict for c in claims(cells_of(make_stats("pick_cup", "D0", "momagen")), [], have_datasets=False)]
    assert verdicts == [NO_DATA] * 4


# ------------------------------------------------------------------ diversity numbers

def test_convex_area_and_degenerate_sets():
    assert convex_area(np.array([[0, 0], [1, 0], [1, 2], [0, 2], [0.5, 1]])) == pytest.approx(2.0)
    assert convex_area(np.array([[0, 0], [1, 1], [2, 2]])) == 0.0
    assert convex_area(np.array([[0, 0], [0, 0], [0, 0]])) == 0.0 and np.isnan(convex_area(np.array([[0, 0], [1, 1]])))


def test_circular_std_wraps_around():
    assert circular_std(np.array([0.3, 0.3, 0.3])) == pytest.approx(0.0, abs=1e-6)
    assert circular_std(np.array([np.pi - 0.1, -np.pi + 0.1])) == pytest.approx(circular_std(np.array([-0.1, 0.1])))


def test_pca_finds_the_main_axis():
    rng = np.random.default_rng(0)
    X = np.outer(rng.normal(size=200), [3.0, 4.0, 0.0]) / 5 + 0.01 * rng.normal(size=(200, 3))
    mean, axes, explained = pca(X)
    assert abs(axes[0] @ np.array([0.6, 0.8, 0.0])) == pytest.approx(1.0, abs=1e-3) and explained[0] > 0.99


def test_arrival_is_the_earliest_pregrasp_step_of_each_phase():
    annotation = {"phases": [{"type": "uncoordinated", "left": {"mp_end_step": 120}, "right": None},
                             {"type": "coordinated", "left": {"mp_end_step": 400}, "right": {"mp_end_step": 380}}]}
    assert arrival_steps(annotation, 1000) == [120, 380]
    assert arrival_steps(None, 10) == []


def test_cells_of_different_commits_are_refused_and_one_commit_is_printed(tmp_path):
    for method, commit in (("momagen", "aaaaaaaaaaaa"), ("momagen_no_vis", "aaaaaaaaaaaa")):
        s = make_stats("pick_cup", "D0", method) | {"commit": commit}
        (tmp_path / f"pick_cup_D0_{method}.json").write_text(json.dumps(s))
    md = (write_report(tmp_path) / "report.md").read_text()
    assert "measured at commit `aaaaaaaaaaaa`" in md
    # the two methods' synthetic attempt logs are identical: the report says they are one measurement
    assert "`momagen` and `momagen_no_vis` gave the same outcome" in md
    s = make_stats("tidy_table", "D0", "momagen") | {"commit": "bbbbbbbbbbbb"}
    (tmp_path / "tidy_table_D0_momagen.json").write_text(json.dumps(s))
    with pytest.raises(MomagenError, match="different code .*aaaaaaaaaaaa.*bbbbbbbbbbbb"):
        write_report(tmp_path, tmp_path / "again")
