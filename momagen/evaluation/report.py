"""``python -m momagen.report DIR [--out REPORT_DIR]``: the paper's section 4.3 from an experiment grid.

``DIR`` is a grid of ``python -m momagen.experiment`` (``DIR/<task>/<level>/<method>/stats.json`` with
the cell's datasets under ``parts/``) or a folder of copied stats (``DIR/<task>_<level>_<method>.json``,
as ``--results`` writes them; without datasets the diversity panels are skipped with a note). Any
subset of the grid works: a missing cell is shown as "–". Writes to ``REPORT_DIR`` (default
``DIR/report``):

    index.html               every table, figure and the claims on one page
    report.md                the same tables and the claims as markdown (to commit)
    cells.csv                one row per cell: attempts, successes, rate, visibility, seconds
    success_rate.csv         the paper's Table 2: rows (level, method), columns task
    visibility.csv           the paper's Table 3, same shape: mean navigation visibility of the successful demos
    visibility_hist.png      the paper's Figure 5: per-demo navigation visibility per method, a panel per task x level
    diversity_<task>.png     the paper's Figure 4: (a) initial object xy, (b) base poses at navigation arrival,
                             (c) end-effector xy, (d) PCA of arm + torso joint positions; by method and level
    diversity.csv            the diversity numbers per task, method and level (see DIVERSITY_NOTE)
    failures_by_level.png    share of each failure class per level (a panel per method)
    failures_by_step.png     failures per task step (the search's failure phase), a panel per task
    failures.csv, failure_steps.csv
    compute_time.png         per-attempt wall time of each component as box plots, per level
    compute_share.png        each component's share of the episode (successful attempts), per level
    compute.csv

The claims section checks four statements of the paper against the numbers (see :func:`claims`).
"""

from __future__ import annotations

import csv
import html
import io
import json
import math
import re
from collections import Counter, defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial import ConvexHull, QhullError  # noqa: E402
from scipy.stats import binomtest, bootstrap  # noqa: E402

from momagen.cli import ArgumentParser  # noqa: E402
from momagen.errors import MomagenError  # noqa: E402
from momagen.evaluation import paper  # noqa: E402
from momagen.evaluation.paper import paper_value  # noqa: E402
from momagen.io.demos import list_demos, load_demo  # noqa: E402
from momagen.io.provenance import NOT_RECORDED  # noqa: E402
from momagen.tamp.tree import COMPONENTS, FAILURES  # noqa: E402
from momagen.taskspec.levels import LEVELS
from momagen.taskspec.task import load_task  # noqa: E402
from momagen.world.robot import load_robot  # noqa: E402

MISSING = "–"
PAPER_TASKS = ("pick_cup", "tidy_table", "put_dishes_away", "clean_frying_pan")
PAPER_METHODS = ("momagen", "skillmimicgen", "dexmimicgen", "mimicgen", "momagen_no_soft_vis", "momagen_no_hard_vis",
                 "momagen_no_vis")
BASELINES = ("skillmimicgen", "dexmimicgen", "mimicgen")
ABLATIONS = ("momagen_no_soft_vis", "momagen_no_hard_vis", "momagen_no_vis")
VISIBILITY_TASKS = ("tidy_table", "put_dishes_away", "clean_frying_pan")
NAV_FAILURES = ("base_sampling", "base_ik", "base_plan")
FULL = "momagen"
ARM_TORSO_GROUPS = ("torso", "left_arm", "right_arm")
MAX_DEMOS = 50  # per (method, level), as the paper's Figure 4 (50 trajectories)
FRAME_STRIDE = 10  # every 10th frame for end-effector positions and joint PCA
LEVEL_MARKERS = {"D0": "o", "D1": "s", "D2": "^"}
ARROW_M = 0.15  # heading arrows of the base poses
DIVERSITY_NOTE = (
    "Base poses are taken at each navigation arrival: the base pose at the phase's pregrasp step (the earliest "
    "`mp_end_step` of its arms, when the base has stopped and the arm is about to reach). Base area is the convex "
    "hull area (scipy ConvexHull) of the arrival positions of each phase, summed over phases (– with fewer than 3 "
    "demos, 0 when the positions coincide or lie on a line); heading spread is the circular standard deviation of "
    "the arrival headings, averaged over phases. Object area is the same hull of the initial position of the first "
    "phase's object; end-effector area that of both end effectors' xy over every 10th frame of every demo. Joint "
    "variance is the total variance (sum over joints) of the 16 arm + torso joint positions over every 10th frame; "
    "PC1/PC2 variance is that of the group's frames along the first two principal components of all of the task's "
    "frames pooled (numpy SVD). At most 50 demos per method and level.")


# ------------------------------------------------------------------ loading cells

@dataclass
class CellData:
    """One cell's merged stats and the datasets holding its demos (none for copied stats)."""

    stats: dict
    datasets: list[Path] = field(default_factory=list)

    @property
    def key(self) -> tuple[str, str, str]:
        return self.stats["task"], self.stats["level"], self.stats["method"]


def is_cell_stats(data: object) -> bool:
    """Whether ``data`` is a ``stats.json`` of momagen.search / momagen.experiment (not, e.g., a benchmark line)."""
    return (isinstance(data, dict) and {"task", "level", "method", "attempts", "successes", "failures", "time"} <= set(data)
            and isinstance(data.get("visibility_nav"), dict))


def check_cell_values(data: dict, path: Path) -> None:
    """The numbers a report is made of have the types and ranges momagen.search writes; else a
    :class:`MomagenError` naming the file and the field."""
    def bad(fld: str, expected: str, value: object) -> MomagenError:
        return MomagenError(f"{path}, field '{fld}': expected {expected}, got {value!r:.60}")

    def number(value: object) -> bool:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)

    for fld in ("task", "level", "method"):
        if not isinstance(data[fld], str):
            raise bad(fld, "a name", data[fld])
    for fld in ("attempts", "successes"):
        if not (isinstance(data[fld], int) and not isinstance(data[fld], bool) and data[fld] >= 0):
            raise bad(fld, "a count >= 0", data[fld])
    if data["successes"] > data["attempts"]:
        raise bad("successes", f"at most attempts ({data['attempts']})", data["successes"])
    if not isinstance(data["failures"], dict) or not all(
            isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in data["failures"].values()):
        raise bad("failures", "a mapping of failure class to count >= 0", data["failures"])
    per_demo = data["visibility_nav"].get("per_demo", [])
    if not isinstance(per_demo, list) or not all(v is None or (number(v) and 0 <= v <= 1) or
                                                 (isinstance(v, float) and math.isnan(v)) for v in per_demo):
        raise bad("visibility_nav.per_demo", "a list of fractions in [0, 1]", per_demo)
    t = data["time"]
    if not isinstance(t, dict) or not number(t.get("total_s", 0)) or not isinstance(t.get("by_component", {}), dict) \
            or not all(number(v) and v >= 0 for v in t.get("by_component", {}).values()):
        raise bad("time", "total_s and by_component seconds >= 0", t)
    log = data.get("attempt_log", [])
    if not isinstance(log, list) or not all(isinstance(e, dict) and isinstance(e.get("attempt"), int) for e in log):
        raise bad("attempt_log", "a list of attempts with an integer 'attempt'", log)


def _read_json(path: Path) -> object:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def load_cells(root: Path) -> tuple[list[CellData], list[str]]:
    """Every cell under ``root`` (grid layout and flat copied stats) and notes on files that were skipped."""
    root = Path(root)
    if not root.is_dir():
        raise MomagenError(f"{root} is not a folder; give a grid folder of momagen.experiment or a folder of its "
                           f"copied stats (--results)")
    cells: dict[tuple[str, str, str], CellData] = {}
    notes = []
    grid = [(p, sorted(p.parent.rglob("dataset.hdf5"))) for p in sorted(root.glob("*/*/*/stats.json"))]
    flat = [(p, []) for p in sorted(root.glob("*.json"))]
    for path, datasets in grid + flat:
        data = _read_json(path)
        if not is_cell_stats(data):
            notes.append(f"skipped {path}: not a cell's stats.json")
            continue
        check_cell_values(data, path)
        cell = CellData(data, datasets)
        if cell.key in cells:
            notes.append(f"skipped {path}: cell {' '.join(cell.key)} already read from another file")
            continue
        cells[cell.key] = cell
    if not cells:
        raise MomagenError(f"no cell stats under {root}: expected <task>/<level>/<method>/stats.json (a grid of "
                           f"momagen.experiment) or <task>_<level>_<method>.json files")
    return list(cells.values()), notes


def ordered(names: Iterable[str], preferred: Sequence[str]) -> list[str]:
    """``names`` without repeats, those in ``preferred`` first in its order, the rest sorted."""
    names = set(names)
    return [n for n in preferred if n in names] + sorted(names - set(preferred))


def registry_methods() -> list[str]:
    from momagen.tamp.methods import METHODS

    return list(dict.fromkeys([*PAPER_METHODS, *METHODS]))


# ------------------------------------------------------------------ tables

@dataclass
class Table:
    """A small table rendered as markdown, CSV and HTML; cells are strings."""

    title: str
    header: list[str]
    rows: list[list[str]]
    note: str = ""

    def markdown(self) -> str:
        lines = [f"### {self.title}", "", "| " + " | ".join(self.header) + " |", "|" + "---|" * len(self.header)]
        lines += ["| " + " | ".join(r) + " |" for r in self.rows]
        return "\n".join(lines + ([f"\n{self.note}"] if self.note else [])) + "\n"

    def csv(self) -> str:
        buf = io.StringIO()
        writer = csv.writer(buf)
        writer.writerow(self.header)
        writer.writerows([["" if v == MISSING else v for v in r] for r in self.rows])
        return buf.getvalue()

    def html(self) -> str:
        head = "".join(f"<th>{html.escape(h)}</th>" for h in self.header)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(v)}</td>" for v in r) + "</tr>" for r in self.rows)
        note = f"<p class='note'>{inline_html(self.note)}</p>" if self.note else ""
        return f"<h3>{html.escape(self.title)}</h3><table><tr>{head}</tr>{body}</table>{note}"


def fmt(value: float | None, digits: int = 2) -> str:
    return MISSING if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def grid_axes(cells: Sequence[CellData]) -> tuple[list[str], list[str], dict[str, list[str]]]:
    """Tasks (paper order), levels, and per level the methods that have a cell there (paper order)."""
    tasks = ordered((c.key[0] for c in cells), PAPER_TASKS)
    levels = ordered((c.key[1] for c in cells), LEVELS)
    methods = registry_methods()
    per_level = {lv: ordered((c.key[2] for c in cells if c.key[1] == lv), methods) for lv in levels}
    return tasks, levels, per_level


def paper_table(cells: Sequence[CellData], title: str, value, paper: dict, note: str = "") -> Table:
    """Rows (level, method), columns task, as the paper's Tables 2 and 3: per task ``value(stats)`` (a
    cell's text) and the paper's number from ``paper`` (:mod:`momagen.evaluation.paper`) beside it."""
    by_key = {c.key: c.stats for c in cells}
    tasks, levels, per_level = grid_axes(cells)
    rows = [[lv, m, *(text for t in tasks for text in (
                value(by_key[(t, lv, m)]) if (t, lv, m) in by_key else MISSING, fmt(paper_value(paper, t, lv, m))))]
            for lv in levels for m in per_level[lv]]
    return Table(title, ["level", "method", *(h for t in tasks for h in (t, f"{t} (paper)"))], rows, note)


def wilson_interval(successes: int, attempts: int) -> tuple[float, float] | None:
    """The 95% Wilson score interval of a success rate (scipy's), or None without attempts."""
    if attempts < 1:
        return None
    ci = binomtest(int(successes), int(attempts)).proportion_ci(0.95, method="wilson")
    return float(ci.low), float(ci.high)


def bootstrap_interval(values: Sequence[float]) -> tuple[float, float] | None:
    """A 95% percentile-bootstrap interval of a mean (scipy's, 2000 resamples, seeded: the report is
    the same every time), or None for fewer than two values; equal values give that value twice."""
    x = np.asarray([v for v in values if v is not None and not math.isnan(v)], float)
    if len(x) < 2:
        return None
    if np.all(x == x[0]):
        return float(x[0]), float(x[0])
    ci = bootstrap((x,), np.mean, confidence_level=0.95, n_resamples=2000, method="percentile",
                   random_state=np.random.default_rng(0)).confidence_interval
    return float(ci.low), float(ci.high)


def with_interval(value: float | None, interval: tuple[float, float] | None) -> str:
    text = fmt(value)
    return text if interval is None or text == MISSING else f"{text} [{interval[0]:.2f}, {interval[1]:.2f}]"


def success_text(stats: dict) -> str:
    return with_interval(stats["success_rate"], wilson_interval(stats["successes"], stats["attempts"]))


def success_table(cells: Sequence[CellData]) -> Table:
    return paper_table(cells, "Generation success rate (paper Table 2)", success_text, paper.SUCCESS,
                       "Successful attempts / attempts with its 95% Wilson interval; the attempts per cell are in "
                       "cells.csv. The paper's columns are its Table 2 (its baselines are 0 at D1 and D2); – where it "
                       "has no number.")


def visibility_values(stats: dict) -> list[float]:
    return [v for v in stats["visibility_nav"].get("per_demo", []) if v is not None and not math.isnan(v)]


def visibility_mean(stats: dict) -> float | None:
    vis = visibility_values(stats)
    return float(np.mean(vis)) if vis else None


def visibility_text(stats: dict) -> str:
    return with_interval(visibility_mean(stats), bootstrap_interval(visibility_values(stats)))


def visibility_table(cells: Sequence[CellData]) -> Table:
    return paper_table(cells, "Target visibility during navigation (paper Table 3)", visibility_text, paper.VISIBILITY,
                       "Mean over successful demos of the share of navigation frames whose eyes segmentation shows the "
                       "target, with a 95% bootstrap interval of the mean; – where a cell has no successful demo. The "
                       "paper's columns are its Table 3.")


def grasp_mode(stats: dict) -> str:
    """How the cell's objects were held: ``physical`` (finger friction) or ``assisted`` (a joint made
    when both fingers touch). Stats written before the mode was recorded come from runs that always
    used assisted grasps."""
    return str(stats.get("grasp_mode") or "assisted (not recorded)")


def grasp_note(cells: Sequence[CellData]) -> str:
    modes = Counter(grasp_mode(c.stats) for c in cells)
    return ("Grasps: " + ", ".join(f"{n} cells {m}" for m, n in sorted(modes.items())) +
            ". `assisted` holds an object by a fixed joint made as soon as both fingers touch it (OmniGibson-style); "
            "`physical` by finger friction and force alone.")


def cells_table(cells: Sequence[CellData]) -> Table:
    """One row per cell, in table order: attempts, successes, rate, visibility, process seconds, datasets."""
    tasks, levels, per_level = grid_axes(cells)
    by_key = {c.key: c for c in cells}
    rows = []
    for key in ((t, lv, m) for t in tasks for lv in levels for m in per_level[lv]):
        if key in by_key:
            s, n = by_key[key].stats, len(by_key[key].datasets)
            rows.append([*key, grasp_mode(s), str(s["attempts"]), str(s["successes"]), fmt(s["success_rate"], 4),
                         fmt(visibility_mean(s), 4), fmt(s["time"].get("total_s"), 1), fmt(s["time"].get("per_success_s"), 1),
                         str(n), commit_of(s)])
    return Table("Cells", ["task", "level", "method", "grasp_mode", "attempts", "successes", "success_rate", "visibility_nav",
                           "process_s", "s_per_success", "datasets", "commit"], rows)


def same_attempts_notes(cells: Sequence[CellData]) -> list[str]:
    """A line for every two methods of one (task, level) whose attempts came out the same, attempt
    for attempt (success, failure class, steps and visibility of each index): their numbers are one
    measurement, not two agreeing ones."""
    by_cell: dict[tuple[str, str], dict[str, dict]] = defaultdict(dict)
    for c in cells:
        log = {e["attempt"]: (e["success"], e["failure"], e.get("steps"), e.get("visibility_nav"))
               for e in c.stats.get("attempt_log", [])}
        if log:
            by_cell[c.key[:2]][c.key[2]] = log
    notes = []
    for (task, level), logs in by_cell.items():
        methods = ordered(logs, registry_methods())
        for i, a in enumerate(methods):
            for b in methods[i + 1:]:
                if logs[a] == logs[b]:
                    notes.append(f"{task} {level}: `{a}` and `{b}` gave the same outcome, steps and visibility on "
                                 f"each of their {len(logs[a])} attempts: what tells them apart never changed a "
                                 "choice of the search there (e.g. a visibility constraint that every chosen "
                                 "candidate met anyway), so their two numbers are one measurement.")
    return notes


def commit_of(stats: dict) -> str:
    return str(stats.get("commit") or NOT_RECORDED)


def one_commit(cells: Sequence[CellData]) -> str:
    """The commit every cell was measured at; a report over cells of different code is refused (a
    number is only comparable with numbers of the same code), naming each commit and its cells."""
    by_commit: dict[str, list[str]] = defaultdict(list)
    for c in cells:
        by_commit[commit_of(c.stats)].append("/".join(c.key))
    if len(by_commit) == 1 and " + " not in next(iter(by_commit)):
        return next(iter(by_commit))
    listing = "; ".join(f"{commit}: {', '.join(keys[:4])}{' ...' if len(keys) > 4 else ''} ({len(keys)} cells)"
                        for commit, keys in sorted(by_commit.items()))
    raise MomagenError(f"the cells were measured with different code ({listing}); re-run the cells of the other "
                       "commits at one commit (momagen.experiment resumes a grid cell by cell), or report each "
                       "commit's cells from a folder of their own")


# ------------------------------------------------------------------ figures: shared helpers

def colours(names: Sequence[str]) -> dict[str, tuple]:
    cmap = plt.get_cmap("tab10")
    return {n: cmap(i % 10) for i, n in enumerate(names)}


def method_colours(cells: Sequence[CellData]) -> dict[str, tuple]:
    """One colour per method, the same in every figure (registry order, then any other method of the cells)."""
    return colours(ordered({*registry_methods(), *(c.key[2] for c in cells)}, registry_methods()))


def placeholder(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=9, color="grey")
    ax.set_xticks([])
    ax.set_yticks([])


def save(fig, path: Path, legend: tuple[list, list] | None = None) -> Path:
    """Lay out, write and close ``fig``; ``legend`` (handles, labels) goes in rows below the panels."""
    bottom = 0.0
    if legend is not None and legend[1]:
        ncol = min(len(legend[1]), 6)
        rows = -(-len(legend[1]) // ncol)
        fig.legend(*legend, loc="lower center", ncol=ncol, fontsize=8, markerscale=1.5)
        bottom = min(0.45, (0.3 + 0.25 * rows) / fig.get_figheight())
    fig.tight_layout(rect=(0, bottom, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ------------------------------------------------------------------ visibility histogram (Figure 5)

def plot_visibility_hist(cells: Sequence[CellData], path: Path) -> Path:
    """Per-demo navigation visibility (%) per method, one panel per task x level."""
    tasks, levels, per_level = grid_axes(cells)
    colour = method_colours(cells)
    by_key = {c.key: c.stats for c in cells}
    fig, axes = plt.subplots(len(levels), len(tasks), figsize=(3.6 * len(tasks), 2.8 * len(levels)), squeeze=False)
    bins = np.linspace(0, 100, 11)
    for i, lv in enumerate(levels):
        for j, t in enumerate(tasks):
            ax = axes[i][j]
            drawn = False
            for m in per_level[lv]:
                s = by_key.get((t, lv, m))
                vis = [100 * v for v in (s["visibility_nav"].get("per_demo", []) if s else [])
                       if v is not None and not math.isnan(v)]
                if vis:
                    ax.hist(vis, bins=bins, histtype="step", linewidth=1.6, color=colour[m], label=f"{m} ({len(vis)})")
                    drawn = True
            ax.set_title(f"{t} {lv}", fontsize=9)
            if drawn:
                ax.set_xlabel("% of navigation frames with the target visible", fontsize=8)
                ax.set_ylabel("demos", fontsize=8)
                ax.legend(fontsize=6)
            else:
                placeholder(ax, "no successful demos")
    return save(fig, path)


# ------------------------------------------------------------------ diversity (Figure 4)

@dataclass
class DemoSample:
    """What the diversity panels need from one generated demo."""

    objects_xy: dict[str, np.ndarray]  # initial xy of each recorded object
    target: str | None  # the object the first phase is about (its first arm's object_ref)
    arrivals: list[np.ndarray]  # per phase: base (x, y, yaw) at navigation arrival
    eef_xy: np.ndarray  # (N, 2): both end effectors, every FRAME_STRIDE-th frame
    joints: np.ndarray  # (N, 16): torso + arms, every FRAME_STRIDE-th frame


def first_target(annotation: dict | None, objects: Iterable[str]) -> str | None:
    """The first phase's first object_ref that is a recorded object (the cup, the teacup, plate A, the pan)."""
    objects = set(objects)
    for phase in (annotation or {}).get("phases", []):
        for side, a in phase.items():
            if side != "type" and isinstance(a, dict) and a.get("object_ref") in objects:
                return a["object_ref"]
    return None


def arrival_steps(annotation: dict | None, num_steps: int) -> list[int]:
    """Per phase, the step the base has arrived: the earliest ``mp_end_step`` of the phase's arms."""
    steps = []
    for phase in (annotation or {}).get("phases", []):
        ends = [a["mp_end_step"] for side, a in phase.items() if side != "type" and isinstance(a, dict)]
        if ends:
            steps.append(int(min(max(min(ends), 0), num_steps - 1)))
    return steps


@cache
def arm_torso_joints(robot: str) -> tuple[str, ...]:
    spec = load_robot(robot)
    return tuple(j for g in ARM_TORSO_GROUPS for j in spec.joint_groups[g])


def demo_sample(path: Path, index: int) -> DemoSample:
    demo = load_demo(path, index)
    names = arm_torso_joints(demo.attrs.get("robot", "r1"))
    columns = [demo.joint_names.index(j) for j in names]
    base = demo.obs.base_pose
    return DemoSample(objects_xy={n: p[0, :2] for n, p in demo.obs.object_poses.items()},
                      target=first_target(demo.annotation, demo.obs.object_poses),
                      arrivals=[base[t] for t in arrival_steps(demo.annotation, demo.num_steps)],
                      eef_xy=demo.obs.eef_pose[::FRAME_STRIDE, :, :2].reshape(-1, 2),
                      joints=demo.obs.q[::FRAME_STRIDE][:, columns])


def read_samples(datasets: Sequence[Path], limit: int = MAX_DEMOS) -> list[DemoSample]:
    samples = []
    for path in datasets:
        for name in list_demos(path):
            if len(samples) >= limit:
                return samples
            samples.append(demo_sample(path, int(name[5:])))
    return samples


def convex_area(points: np.ndarray) -> float:
    """Area (m²) of the convex hull of 2-D ``points``: NaN for fewer than 3 points (no area to speak of),
    0 when they coincide or lie on a line."""
    points = np.asarray(points, float).reshape(-1, 2)
    if len(points) < 3:
        return float("nan")
    distinct = np.unique(np.round(points, 6), axis=0)
    if len(distinct) < 3:
        return 0.0
    try:
        return float(ConvexHull(distinct).volume)
    except QhullError:
        return 0.0


def circular_std(angles: np.ndarray) -> float:
    """Circular standard deviation (rad) of ``angles``: sqrt(-2 ln R) with R the mean resultant length."""
    angles = np.asarray(angles, float)
    if angles.size == 0:
        return float("nan")
    r = float(np.hypot(np.mean(np.cos(angles)), np.mean(np.sin(angles))))
    return float(np.sqrt(-2.0 * np.log(min(max(r, 1e-12), 1.0))))


def pca(X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, principal axes (rows) and explained variance ratio of the rows of ``X`` (numpy SVD)."""
    mean = X.mean(axis=0)
    _, s, vt = np.linalg.svd(X - mean, full_matrices=False)
    var = s**2
    return mean, vt, var / var.sum() if var.sum() > 0 else var


def phase_arrivals(samples: Sequence[DemoSample]) -> list[np.ndarray]:
    """Per phase index, the (n, 3) arrival base poses of the demos that have that phase."""
    phases = max((len(s.arrivals) for s in samples), default=0)
    return [np.array([s.arrivals[k] for s in samples if len(s.arrivals) > k]) for k in range(phases)]


def heading_spread_deg(arrivals: Sequence[np.ndarray]) -> float:
    """Circular std of the arrival headings of each phase, averaged over phases (degrees)."""
    return float(np.degrees(np.mean([circular_std(a[:, 2]) for a in arrivals]))) if arrivals else float("nan")


def diversity_numbers(samples: Sequence[DemoSample], mean: np.ndarray, axes: np.ndarray) -> dict[str, float]:
    """The numbers of DIVERSITY_NOTE for one (method, level) group; ``mean``/``axes`` are the task's pooled PCA."""
    arrivals = [a for a in phase_arrivals(samples) if len(a)]
    targets = np.array([s.objects_xy[s.target] for s in samples if s.target]).reshape(-1, 2)
    joints = np.concatenate([s.joints for s in samples])
    projected = (joints - mean) @ axes[:2].T
    return {"demos": len(samples),
            "object_area_m2": convex_area(targets),
            "base_area_m2": sum(convex_area(a[:, :2]) for a in arrivals) if arrivals else float("nan"),
            "heading_spread_deg": heading_spread_deg(arrivals),
            "eef_area_m2": convex_area(np.concatenate([s.eef_xy for s in samples])),
            "joint_var_rad2": float(np.var(joints, axis=0).sum()),
            "pc1_var": float(np.var(projected[:, 0])),
            "pc2_var": float(np.var(projected[:, -1])) if projected.shape[1] > 1 else float("nan")}


@dataclass
class TaskDiversity:
    """One task's diversity: demo samples per (method, level), the pooled PCA, and the numbers."""

    task: str
    groups: dict[tuple[str, str], list[DemoSample]]
    mean: np.ndarray
    axes: np.ndarray
    explained: np.ndarray
    numbers: dict[tuple[str, str], dict[str, float]]


def task_diversity(task: str, cells: Sequence[CellData]) -> TaskDiversity | None:
    """The diversity of ``task`` from the datasets of its cells; None when it has no demo on disk."""
    levels = ordered((c.key[1] for c in cells), LEVELS)
    methods = ordered((c.key[2] for c in cells), registry_methods())
    mine = sorted((c for c in cells if c.key[0] == task and c.datasets),
                  key=lambda c: (levels.index(c.key[1]), methods.index(c.key[2])))
    groups = {(c.key[2], c.key[1]): s for c in mine if (s := read_samples(c.datasets))}
    if not groups:
        return None
    pooled = np.concatenate([s.joints for samples in groups.values() for s in samples])
    mean, axes, explained = pca(pooled)
    numbers = {g: diversity_numbers(samples, mean, axes) for g, samples in groups.items()}
    return TaskDiversity(task, groups, mean, axes, explained, numbers)


def group_colour(method_colour: tuple, level: str) -> tuple:
    """A method's colour shaded by level: D0 as is, D1 darker, D2 lighter."""
    rgb = np.array(method_colour[:3])
    shaded = {"D1": rgb * 0.6, "D2": rgb + (1 - rgb) * 0.45}.get(level, rgb)
    return (*shaded, 1.0)


def plot_diversity(div: TaskDiversity, path: Path, method_colour: dict[str, tuple]) -> Path:
    """Figure 4's four panels for one task; a group's colour is its method's shaded by level, its marker the level's."""
    fig, axes = plt.subplots(1, 4, figsize=(18, 5))
    for (method, level), samples in div.groups.items():
        colour = group_colour(method_colour[method], level)
        style = {"color": colour, "marker": LEVEL_MARKERS.get(level, "o"), "label": f"{method} {level} ({len(samples)})"}
        objects = np.array([xy for s in samples for xy in s.objects_xy.values()]).reshape(-1, 2)
        axes[0].scatter(objects[:, 0], objects[:, 1], s=16, alpha=0.8, **style)
        arrivals = np.array([a for s in samples for a in s.arrivals]).reshape(-1, 3)
        heading = ARROW_M * np.stack([np.cos(arrivals[:, 2]), np.sin(arrivals[:, 2])], axis=1)
        axes[1].quiver(arrivals[:, 0], arrivals[:, 1], heading[:, 0], heading[:, 1], color=colour, angles="xy",
                       scale_units="xy", scale=1, width=0.004, alpha=0.8)
        axes[1].scatter(arrivals[:, 0], arrivals[:, 1], s=12, **style)
        axes[1].scatter(arrivals[:, 0] + heading[:, 0], arrivals[:, 1] + heading[:, 1], s=0)  # keep the tips in view
        eef = np.concatenate([s.eef_xy for s in samples])
        axes[2].scatter(eef[:, 0], eef[:, 1], s=3, alpha=0.35, **style)
        proj = (np.concatenate([s.joints for s in samples]) - div.mean) @ div.axes[:2].T
        axes[3].scatter(proj[:, 0], proj[:, -1], s=3, alpha=0.35, **style)
    titles = ["(a) initial object xy (m)", "(b) base at navigation arrival (xy m, heading)",
              "(c) end-effector xy, every 10th frame (m)",
              f"(d) arm + torso joints, PC1-PC2 ({100 * div.explained[:2].sum():.0f}% of variance)"]
    for ax, title in zip(axes, titles):
        ax.set_title(title, fontsize=9)
        if ax is not axes[3]:
            ax.set_aspect("equal", adjustable="datalim")
            ax.margins(0.15)
    axes[3].set_xlabel("PC1")
    axes[3].set_ylabel("PC2")
    fig.suptitle(f"{div.task}: diversity of the generated demos (demos per group in brackets)", fontsize=11)
    return save(fig, path, axes[0].get_legend_handles_labels())


DIVERSITY_COLUMNS = ("object_area_m2", "base_area_m2", "heading_spread_deg", "eef_area_m2", "joint_var_rad2", "pc1_var",
                     "pc2_var")


def diversity_table(divs: Sequence[TaskDiversity]) -> Table:
    rows = []
    for d in divs:
        for (method, level), n in d.numbers.items():
            rows.append([d.task, level, method, str(n["demos"])]
                        + [fmt(n[k], 1 if k == "heading_spread_deg" else 3) for k in DIVERSITY_COLUMNS])
    explained = "; ".join(f"{d.task}: PC1 {100 * d.explained[0]:.0f}%, PC2 {100 * d.explained[1]:.0f}%, "
                          f"PC3 {100 * d.explained[2]:.0f}%" for d in divs if d.explained.size >= 3)
    return Table("Diversity of the generated demos (paper Figure 4)", ["task", "level", "method", "demos", *DIVERSITY_COLUMNS],
                 rows, DIVERSITY_NOTE + (f" Variance explained by the pooled components: {explained}." if explained else ""))


# ------------------------------------------------------------------ failures

def analysed_method(cells: Sequence[CellData]) -> str | None:
    """Failure steps and compute cost are analysed for full momagen, as in the paper; for every method when the
    cells have none (None)."""
    return FULL if any(c.key[2] == FULL for c in cells) else None


def analysed(cells: Sequence[CellData]) -> list[CellData]:
    method = analysed_method(cells)
    return [c for c in cells if method is None or c.key[2] == method]

def failed_attempts(stats: dict) -> list[dict]:
    """The failed attempts of a cell (from ``attempt_log``; from the ``failures`` counts when there is none)."""
    log = stats.get("attempt_log")
    if log is not None:
        return [a | {"failure": a.get("failure") or "timeout"} for a in log if not a.get("success")]
    return [{"failure": k, "phase": None} for k, n in stats["failures"].items() for _ in range(n)]


def failure_counts(cells: Sequence[CellData], level: str, method: str | None = None,
                   tasks: Sequence[str] | None = None) -> Counter:
    counts: Counter = Counter()
    for c in cells:
        t, lv, m = c.key
        if lv == level and (method is None or m == method) and (tasks is None or t in tasks):
            counts.update(c.stats["failures"])
    return counts


def failures_table(cells: Sequence[CellData]) -> Table:
    _, levels, per_level = grid_axes(cells)
    rows = []
    for lv in levels:
        for m in per_level[lv]:
            counts = failure_counts(cells, lv, m)
            total = sum(counts.values())
            rows.append([lv, m, str(total)] + [fmt(counts[k] / total if total else None) for k in FAILURES])
    return Table("Share of each failure class (all tasks pooled)", ["level", "method", "failures", *FAILURES], rows,
                 "Share of the failed attempts of that level and method in each class; – where there were no failures.")


def failure_colours() -> dict[str, tuple]:
    return dict(zip(FAILURES, plt.get_cmap("tab10")(np.arange(len(FAILURES)) % 10)))


def failure_legend() -> tuple[list, list]:
    return [plt.Rectangle((0, 0), 1, 1, color=c) for c in failure_colours().values()], list(FAILURES)


def plot_failures_by_level(cells: Sequence[CellData], path: Path) -> Path:
    """Stacked shares of the failure classes per level, a panel per method."""
    _, levels, per_level = grid_axes(cells)
    methods = ordered((c.key[2] for c in cells), registry_methods())
    colour = failure_colours()
    fig, axes = plt.subplots(1, len(methods), figsize=(2.6 * len(methods) + 1, 4.4), squeeze=False)
    for ax, m in zip(axes[0], methods):
        has_cells = [m in per_level[lv] for lv in levels]
        bottoms = np.zeros(len(levels))
        totals = np.array([sum(failure_counts(cells, lv, m).values()) for lv in levels], float)
        if not totals.any():
            placeholder(ax, "no failures")
            ax.set_title(m, fontsize=9)
            continue
        for k in FAILURES:
            share = np.array([failure_counts(cells, lv, m)[k] for lv in levels], float) / np.maximum(totals, 1)
            ax.bar(levels, share, bottom=bottoms, color=colour[k])
            bottoms += share
        for x, (n, present) in enumerate(zip(totals, has_cells)):
            ax.text(x, 1.02, f"n={int(n)}" if present else "no cell", ha="center", fontsize=7)
        ax.set_ylim(0, 1.12)
        ax.set_title(m, fontsize=9)
        ax.set_ylabel("share of failures")
    return save(fig, path, failure_legend())


@cache
def step_labels(task: str) -> tuple[str, ...]:
    """Labels of a task's steps (its phases, from the task file), plus 'end' for failures after the last phase."""
    try:
        phases = load_task(task).phases
    except MomagenError:
        return ()
    labels = []
    for k, phase in enumerate(phases):
        arms = [f"{side}:{a.object_ref}" for side, a in phase.arms.items() if a is not None]
        labels.append(f"{k + 1} {' '.join(arms)}")
    return (*labels, "end")


def step_label(task: str, phase: int | None) -> str:
    labels = step_labels(task)
    if phase is None:
        return "unknown"
    return labels[phase] if 0 <= phase < len(labels) else f"step {phase + 1}"


def failures_by_step(cells: Sequence[CellData]) -> dict[str, dict[str, Counter]]:
    """Per task, per step label (in task order), the failure classes of the analysed method, levels pooled."""
    out: dict[str, dict[str, Counter]] = defaultdict(lambda: defaultdict(Counter))
    for c in analysed(cells):
        for a in failed_attempts(c.stats):
            out[c.key[0]][step_label(c.key[0], a.get("phase"))][a["failure"]] += 1
    return {t: {lb: out[t][lb] for lb in ordered(out[t], (*step_labels(t), "unknown"))} for t in out}


def failure_steps_table(cells: Sequence[CellData]) -> Table:
    steps = failures_by_step(cells)
    rows = [[t, label, str(sum(counts.values()))] + [str(counts[k]) for k in FAILURES]
            for t in ordered(steps, PAPER_TASKS) for label, counts in steps[t].items()]
    who = analysed_method(cells) or "every method"
    return Table(f"Failures per task step ({who}, all levels)", ["task", "step", "failures", *FAILURES], rows,
                 "The step is the phase where the attempt's furthest failure happened ('end': after the last phase, "
                 "e.g. the success check; 'unknown': no attempt log).")


def plot_failures_by_step(cells: Sequence[CellData], path: Path) -> Path:
    steps = failures_by_step(cells)
    tasks = ordered((c.key[0] for c in cells), PAPER_TASKS)
    colour = failure_colours()
    fig, axes = plt.subplots(1, len(tasks), figsize=(3.8 * len(tasks) + 1, 4.6), squeeze=False)
    for ax, t in zip(axes[0], tasks):
        labels = ordered({*steps.get(t, {}), *step_labels(t)}, step_labels(t))  # every step, also those without failures
        if not steps.get(t):
            placeholder(ax, "no failures")
            ax.set_title(t, fontsize=9)
            continue
        bottoms = np.zeros(len(labels))
        for k in FAILURES:
            n = np.array([steps[t].get(lb, Counter())[k] for lb in labels], float)
            ax.bar(range(len(labels)), n, bottom=bottoms, color=colour[k])
            bottoms += n
        ax.set_xticks(range(len(labels)), labels, rotation=30, ha="right", fontsize=7)
        ax.set_title(t, fontsize=9)
        ax.set_ylabel("failed attempts")
    fig.suptitle(f"Failures per task step ({analysed_method(cells) or 'every method'}, all levels)", fontsize=10)
    return save(fig, path, failure_legend())


# ------------------------------------------------------------------ compute cost

def attempt_seconds(cells: Sequence[CellData], level: str, successful_only: bool) -> list[dict[str, float]]:
    """Seconds per component of each attempt of the analysed method at ``level``."""
    out = []
    for c in analysed(cells):
        if c.key[1] == level:
            out += [a["seconds"] for a in c.stats.get("attempt_log", [])
                    if "seconds" in a and (a.get("success") or not successful_only)]
    return out


def component_shares(seconds: Sequence[dict[str, float]]) -> dict[str, float]:
    """Mean over episodes of each component's share of the episode's time."""
    shares = defaultdict(list)
    for s in seconds:
        total = sum(s.values())
        for k in COMPONENTS:
            shares[k].append(s.get(k, 0.0) / total if total > 0 else 0.0)
    return {k: float(np.mean(v)) for k, v in shares.items()}


def compute_table(cells: Sequence[CellData]) -> Table:
    _, levels, _ = grid_axes(cells)
    rows = []
    for lv in levels:
        every, ok = attempt_seconds(cells, lv, False), attempt_seconds(cells, lv, True)
        share = component_shares(ok)
        for k in COMPONENTS:
            values = [s.get(k, 0.0) for s in every]
            rows.append([lv, k, str(len(values)), fmt(float(np.mean(values)) if values else None, 2),
                         fmt(float(np.median(values)) if values else None, 2),
                         fmt(float(np.max(values)) if values else None, 2), fmt(share.get(k), 3)])
    who = analysed_method(cells) or "every method"
    return Table("Compute cost per component", ["level", "component", "attempts", "mean_s", "median_s", "max_s",
                                                "share_of_successful_episode"], rows,
                 f"{who}, all tasks; seconds per attempt over every attempt, shares over successful attempts "
                 f"('other' is scene sampling, the visibility metric, the replay audit and bookkeeping).")


def plot_compute_time(cells: Sequence[CellData], path: Path) -> Path:
    _, levels, _ = grid_axes(cells)
    fig, ax = plt.subplots(figsize=(2.2 * len(COMPONENTS) + 1, 4))
    width = 0.8 / max(len(levels), 1)
    level_colour = colours(levels)
    drawn = False
    for i, lv in enumerate(levels):
        seconds = attempt_seconds(cells, lv, False)
        if not seconds:
            continue
        data = [[s.get(k, 0.0) for s in seconds] for k in COMPONENTS]
        pos = np.arange(len(COMPONENTS)) + (i - (len(levels) - 1) / 2) * width
        box = ax.boxplot(data, positions=pos, widths=width * 0.9, patch_artist=True, showfliers=True)
        for patch in box["boxes"]:
            patch.set_facecolor(level_colour[lv])
        ax.plot([], [], color=level_colour[lv], linewidth=8, label=f"{lv} ({len(seconds)} attempts)")
        drawn = True
    if not drawn:
        placeholder(ax, "no attempt log")
    else:
        ax.set_xticks(range(len(COMPONENTS)), COMPONENTS)
        ax.set_yscale("symlog", linthresh=0.1)
        ax.set_ylabel("wall time per attempt (s, log above 0.1)")
        ax.legend(fontsize=8)
    ax.set_title(f"Compute cost per component ({analysed_method(cells) or 'every method'}, every attempt)", fontsize=10)
    return save(fig, path)


def plot_compute_share(cells: Sequence[CellData], path: Path) -> Path:
    _, levels, _ = grid_axes(cells)
    fig, ax = plt.subplots(figsize=(5.5, 4))
    colour = dict(zip(COMPONENTS, plt.get_cmap("tab10")(np.arange(len(COMPONENTS)))))
    shares = {lv: component_shares(attempt_seconds(cells, lv, True)) for lv in levels}
    bottoms = np.zeros(len(levels))
    for k in COMPONENTS:
        v = np.array([shares[lv].get(k, 0.0) * 100 for lv in levels])
        ax.bar(levels, v, bottom=bottoms, color=colour[k], label=k)
        bottoms += v
    if not any(shares.values()):
        placeholder(ax, "no successful attempts")
    ax.set_ylabel("% of the episode")
    ax.set_title(f"Share of the episode ({analysed_method(cells) or 'every method'}, successful attempts)", fontsize=9)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1, 0.5))
    return save(fig, path)


# ------------------------------------------------------------------ the paper's claims

HOLDS, FAILS, NO_DATA = "holds", "does not hold", "not enough data"


@dataclass
class Claim:
    statement: str
    verdict: str
    evidence: str

    def markdown(self) -> str:
        return f"- **{self.statement}** — *{self.verdict}*. {self.evidence}"


def claim_baselines(cells: Sequence[CellData]) -> Claim:
    statement = "(a) The baselines (skillmimicgen, dexmimicgen, mimicgen) reach 0 success at D1 and D2"
    hits = sorted((c.key, c.stats["successes"], c.stats["attempts"]) for c in cells
                  if c.key[2] in BASELINES and c.key[1] in ("D1", "D2"))
    if not hits:
        return Claim(statement, NO_DATA, "No baseline cell at D1 or D2.")
    nonzero = [f"{t} {lv} {m} {s}/{n}" for (t, lv, m), s, n in hits if s > 0]
    if nonzero:
        return Claim(statement, FAILS, f"{len(nonzero)} of {len(hits)} baseline cells at D1/D2 succeed at least once: "
                     f"{', '.join(nonzero)}.")
    methods = ", ".join(ordered({k[2] for k, _, _ in hits}, BASELINES))
    return Claim(statement, HOLDS, f"All {len(hits)} baseline cells at D1/D2 ({methods}; "
                 f"{sum(n for _, _, n in hits)} attempts) have 0 successes.")


def claim_visibility(cells: Sequence[CellData]) -> Claim:
    statement = ("(b) Full momagen has higher navigation visibility than each ablation on tidy_table, put_dishes_away "
                 "and clean_frying_pan")
    by_key = {c.key: c.stats for c in cells}
    higher, lower, missing = [], [], []
    for t in VISIBILITY_TASKS:
        for lv in LEVELS:
            full = by_key.get((t, lv, FULL))
            for ab in ABLATIONS:
                if (t, lv, ab) not in by_key:
                    continue
                a, b = visibility_mean(full) if full else None, visibility_mean(by_key[(t, lv, ab)])
                if a is None or b is None:
                    missing.append(f"{t} {lv} {ab}")
                else:
                    (higher if a > b else lower).append(f"{t} {lv} {a:.2f} vs {ab} {b:.2f}")
    gaps = f" Not comparable (no successful demo of momagen or the ablation): {', '.join(missing)}." if missing else ""
    if not higher and not lower:
        return Claim(statement, NO_DATA, "No pair of momagen and ablation cells with successful demos on these tasks."
                     + gaps)
    if lower:
        listed = f"Not higher in {len(lower)} of {len(higher) + len(lower)} comparisons: {'; '.join(lower)}."
        return Claim(statement, FAILS, listed + (f" Higher in: {'; '.join(higher)}." if higher else "") + gaps)
    return Claim(statement, HOLDS, f"Higher in all {len(higher)} comparisons: {'; '.join(higher)}.{gaps}")


DIVERSITY_CLAIM_KEYS = ("base_area_m2", "heading_spread_deg", "joint_var_rad2")


def claim_diversity(divs: Sequence[TaskDiversity], have_datasets: bool) -> Claim:
    statement = "(c) At D0, momagen's base and joint diversity exceed skillmimicgen's"
    if not have_datasets:
        return Claim(statement, NO_DATA, "No datasets were read (copied stats only); run the report on the grid folder.")
    compared, worse, missing = [], [], []
    for d in divs:
        a, b = d.numbers.get((FULL, "D0")), d.numbers.get(("skillmimicgen", "D0"))
        if a is None or b is None:
            continue
        if any(math.isnan(n[k]) for n in (a, b) for k in DIVERSITY_CLAIM_KEYS):
            missing.append(f"{d.task} ({a['demos']} and {b['demos']} demos; an area needs 3)")
            continue
        compared.append(f"{d.task}: base area {a['base_area_m2']:.3f} vs {b['base_area_m2']:.3f} m², heading spread "
                        f"{a['heading_spread_deg']:.1f} vs {b['heading_spread_deg']:.1f}°, joint variance "
                        f"{a['joint_var_rad2']:.3f} vs {b['joint_var_rad2']:.3f} rad²")
        if not (a["base_area_m2"] > b["base_area_m2"] and a["joint_var_rad2"] > b["joint_var_rad2"]):
            worse.append(d.task)
    gaps = f" Too few demos: {', '.join(missing)}." if missing else ""
    if not compared:
        return Claim(statement, NO_DATA, "No task has enough demos of both momagen and skillmimicgen at D0." + gaps)
    lead = f"Not on {', '.join(worse)}. " if worse else "On every task with both. "
    return Claim(statement, FAILS if worse else HOLDS,
                 lead + "momagen vs skillmimicgen: " + "; ".join(compared) + "." + gaps)


def nav_share(counts: Counter) -> tuple[float | None, int, int]:
    total = sum(counts.values())
    nav = sum(counts[k] for k in NAV_FAILURES)
    return (nav / total if total else None), nav, total


def claim_nav_failures(cells: Sequence[CellData]) -> Claim:
    statement = "(d) D2 raises the share of navigation failures (base_sampling, base_ik, base_plan) compared with D0"
    tasks = sorted({c.key[0] for c in cells if c.key[2] == FULL and c.key[1] == "D0"}
                   & {c.key[0] for c in cells if c.key[2] == FULL and c.key[1] == "D2"})
    if not tasks:
        return Claim(statement, NO_DATA, "No task has momagen cells at both D0 and D2.")
    s0, n0, t0 = nav_share(failure_counts(cells, "D0", FULL, tasks))
    s2, n2, t2 = nav_share(failure_counts(cells, "D2", FULL, tasks))
    evidence = (f"momagen on {', '.join(tasks)}: D0 {n0} of {t0} failures ({fmt(s0)}), "
                f"D2 {n2} of {t2} failures ({fmt(s2)}).")
    if s0 is None or s2 is None:
        return Claim(statement, NO_DATA, evidence + " A level without failures has no share.")
    return Claim(statement, HOLDS if s2 > s0 else FAILS, evidence)


def claims(cells: Sequence[CellData], divs: Sequence[TaskDiversity], have_datasets: bool) -> list[Claim]:
    return [claim_baselines(cells), claim_visibility(cells), claim_diversity(divs, have_datasets),
            claim_nav_failures(cells)]


# ------------------------------------------------------------------ writing the report

HTML_STYLE = ("body{font-family:sans-serif;max-width:1300px;margin:2em auto;color:#222}"
              "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:2px 8px;font-size:13px}"
              "th{background:#eee}img{max-width:100%;border:1px solid #ddd;margin:0.5em 0}.note{color:#555;font-size:13px}")


@dataclass
class Section:
    title: str
    tables: list[Table] = field(default_factory=list)
    figures: list[str] = field(default_factory=list)
    text: list[str] = field(default_factory=list)


def inline_html(text: str) -> str:
    """The little markdown the texts use (``**bold**``, ``*italic*``, backticks, a leading '- ') as HTML."""
    out = html.escape(text.removeprefix("- "))
    out = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", out)
    out = re.sub(r"\*(.+?)\*", r"<i>\1</i>", out)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", out)


def section_html(s: Section) -> str:
    parts = [f"<h2>{html.escape(s.title)}</h2>"] + [f"<p>{inline_html(t)}</p>" for t in s.text]
    parts += [t.html() for t in s.tables]
    parts += [f"<img src='{html.escape(f)}' alt='{html.escape(f)}'>" for f in s.figures]
    return "\n".join(parts)


def section_markdown(s: Section) -> str:
    parts = [f"## {s.title}", ""] + [t + "\n" for t in s.text] + [t.markdown() for t in s.tables]
    parts += [f"![{f}]({f})" for f in s.figures]
    return "\n".join(parts) + "\n"


def write_report(root: Path, out: Path | None = None) -> Path:
    """Build the report of the cells under ``root`` into ``out`` (default ``root/report``); returns ``out``."""
    cells, notes = load_cells(root)
    out = Path(out) if out is not None else Path(root) / "report"
    try:
        return _write_report(root, out, cells, notes)
    except OSError as exc:
        raise MomagenError(f"cannot write the report into {out}: {exc.strerror or exc}"
                           + (f" ({exc.filename})" if exc.filename else "")) from None


def _write_report(root: Path, out: Path, cells: list[CellData], notes: list[str]) -> Path:
    commit = one_commit(cells)
    out.mkdir(parents=True, exist_ok=True)
    tasks, _, _ = grid_axes(cells)
    tables = {"cells": cells_table(cells), "success_rate": success_table(cells), "visibility": visibility_table(cells),
              "failures": failures_table(cells), "failure_steps": failure_steps_table(cells),
              "compute": compute_table(cells)}
    have_datasets = any(c.datasets for c in cells)
    divs = [d for t in tasks if (d := task_diversity(t, cells)) is not None]
    diversity = Section("Diversity")
    if divs:
        tables["diversity"] = diversity_table(divs)
        diversity.tables.append(tables["diversity"])
        diversity.figures += [plot_diversity(d, out / f"diversity_{d.task}.png", method_colours(cells)).name for d in divs]
    else:
        diversity.text.append("Skipped: no dataset was found next to the stats (a folder of copied stats has none); "
                              "run the report on the grid folder of momagen.experiment for these panels.")
    for name, table in tables.items():
        (out / f"{name}.csv").write_text(table.csv())
    sections = [
        Section("How the data was made", text=[f"Every cell was measured at commit `{commit}`.", grasp_note(cells),
                                               *same_attempts_notes(cells)]),
        Section("Claims of the paper, checked", text=[c.markdown() for c in claims(cells, divs, have_datasets)]),
        Section("Success rate", [tables["success_rate"]]),
        Section("Navigation visibility", [tables["visibility"]],
                [plot_visibility_hist(cells, out / "visibility_hist.png").name]),
        diversity,
        Section("Failure analysis", [tables["failures"], tables["failure_steps"]],
                [plot_failures_by_level(cells, out / "failures_by_level.png").name,
                 plot_failures_by_step(cells, out / "failures_by_step.png").name]),
        Section("Compute cost", [tables["compute"]], [plot_compute_time(cells, out / "compute_time.png").name,
                                                      plot_compute_share(cells, out / "compute_share.png").name]),
        Section("Cells", [tables["cells"]], text=notes),
    ]
    header = f"Experiment report: {len(cells)} cells from {root}"
    (out / "report.md").write_text(f"# {header}\n\n" + "\n".join(section_markdown(s) for s in sections))
    body = "\n".join(section_html(s) for s in sections)
    (out / "index.html").write_text(f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(header)}"
                                    f"</title><style>{HTML_STYLE}</style></head><body><h1>{html.escape(header)}</h1>"
                                    f"{body}</body></html>\n")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m momagen.report", description=__doc__.split("\n")[0])
    parser.add_argument("dir", type=Path, help="a grid folder of momagen.experiment, or a folder of its copied stats")
    parser.add_argument("--out", type=Path, default=None, help="report folder (default DIR/report)")
    args = parser.parse_args(argv)
    out = write_report(args.dir, args.out)
    print(f"report: {out / 'index.html'} (tables: {out / 'report.md'})")
    return 0
