"""Why did attempt k fail? The search recording answers it, read back with rerun's own reader.

One real run (pick_cup D2, seed 0, attempts 17-19: one success, two ``base_ik`` failures in phase 0)
with ``--rerun``; the recording is read with :mod:`momagen.io.rerun_read` (rerun's ``RrdReader``).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections import defaultdict

import pytest

from momagen.io.rerun_read import Row, blueprint_views, read_rows
from momagen.tamp.tree import tally_text

ATTEMPTS = (17, 18, 19)


def recorded_run(out, *extra):
    proc = subprocess.run([sys.executable, "-m", "momagen.search", "--task", "pick_cup", "--level", "D2", "--seed", "0",
                           "--first-attempt", str(ATTEMPTS[0]), "--max-attempts", str(len(ATTEMPTS)),
                           "--num-demos", str(len(ATTEMPTS)), "--rerun", "--out", str(out), *extra],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    stats = json.loads((out / "stats.json").read_text())
    return out, stats, read_rows(out / "search.rrd")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return recorded_run(tmp_path_factory.mktemp("search_log") / "run")


def attempt_rows(rows: list[Row], k: int) -> list[Row]:
    return [r for r in rows if r.entity.startswith(f"/attempts/{k:04d}/") and not r.is_static]


def lines(rows: list[Row], k: int, entity: str = "search") -> list[str]:
    return [str(r.values["TextLog:text"]) for r in rows if r.entity == f"/attempts/{k:04d}/{entity}"]


def test_the_run_has_a_success_and_failures(run):
    _, stats, _ = run
    outcomes = {e["attempt"]: (e["success"], e["failure"]) for e in stats["attempt_log"]}
    assert outcomes[17] == (True, None)
    assert outcomes[18] == (False, "base_ik") and outcomes[19] == (False, "base_ik")


def test_each_attempt_has_its_own_stretch_of_the_search_timeline(run):
    _, _, rows = run
    spans = {}
    for k in ATTEMPTS:
        mine = attempt_rows(rows, k)
        assert mine and all("search" in r.times for r in mine)
        assert {r.times["attempt"] for r in mine} == {k}  # the attempt timeline holds k
        spans[k] = (min(r.times["search"] for r in mine), max(r.times["search"] for r in mine))
    for a, b in zip(ATTEMPTS, ATTEMPTS[1:]):
        assert spans[a][1] < spans[b][0], f"attempts {a} and {b} overlap on the search timeline: {spans}"
    # The robot and everything else logged at a tick of attempt k belong to attempt k.
    for r in rows:
        if "search" in r.times and r.entity.startswith("/attempts/"):
            k = int(r.entity.split("/")[2])
            assert spans[k][0] <= r.times["search"] <= spans[k][1]


def test_the_scene_is_logged_at_the_attempts_first_tick(run):
    _, _, rows = run
    for k in ATTEMPTS:
        mine = attempt_rows(rows, k)
        first = min(r.times["search"] for r in mine)
        scene = [r for r in mine if r.entity.startswith(f"/attempts/{k:04d}/scene/")]
        assert scene and {r.times["search"] for r in scene} == {first}
        assert {"cup", "clutter_0"} <= {r.entity.split("/")[4] for r in scene}  # what moves, at the first tick
        furniture = {r.entity.split("/")[4] for r in rows if r.is_static and r.entity.startswith(f"/attempts/{k:04d}/scene/")}
        assert "dining_table" in furniture  # what never moves, static under the attempt


def test_a_blueprint_tab_per_attempt(run):
    out, _, _ = run
    views = blueprint_views(out / "search.rrd")
    for title in ("attempt 17 ok", "attempt 18 ✗ base_ik", "attempt 19 ✗ base_ik"):
        assert title in views and f"{title}: 3-D" in views
    assert "warnings and errors" in views and "summary" in views


def test_the_tally_counts_every_fail_line(run):
    _, stats, rows = run
    for entry in stats["attempt_log"]:
        k, tally = entry["attempt"], entry["tally"]
        fails = [t for t in lines(rows, k) if " [fail] " in t]
        assert tally["failures"] == len(fails) == len(lines(rows, k, "failures"))
        assert sum(tally["causes"].values()) == len(fails)
        collisions = [t for t in fails if "collides" in t]
        assert tally["causes"].get("collision", 0) + tally["causes"].get("contact pose collision", 0) == len(collisions)
        summary = [str(r.values["TextDocument:text"]) for r in rows if r.entity == f"/attempts/{k:04d}/summary"]
        assert len(summary) == 1 and tally_text(tally) in summary[0]
    assert stats["attempt_log"][1]["tally"]["failures"] > 40  # attempt 18 tries dozens of candidates


def test_every_line_names_its_phase_candidate_and_node(run):
    _, _, rows = run
    for k in ATTEMPTS:
        for text in lines(rows, k):
            assert re.match(r"\[(p\d+|-)( #\d+)? n\d+\] \w+ \[(tried|ok|fail|kept)\]", text), text
            if text.split("] ", 1)[1].startswith(("base ", "base_ik ", "torso ")):
                assert " #" in text.split("]")[0], text  # candidate nodes carry their candidate's rank


def test_nodes_are_logged_as_tried_then_decided(run):
    _, _, rows = run
    for k in ATTEMPTS:
        by_node = defaultdict(list)
        for text in lines(rows, k):
            node = re.search(r" n(\d+)\]", text).group(1)
            by_node[node].append(re.search(r"\[(tried|ok|fail|kept)\]", text).group(1))
        for node, outcomes in by_node.items():
            assert len(outcomes) <= 2 and outcomes.count("tried") <= 1, (node, outcomes)
            if len(outcomes) == 2:
                assert outcomes[0] == "tried" and outcomes[1] != "tried", (node, outcomes)
    executes = [t for t in lines(rows, 17) if "] execute [" in t]
    assert any("[tried]" in t for t in executes) and any("[ok]" in t for t in executes)


def test_the_failure_class_agrees_with_the_failing_nodes(run):
    _, stats, rows = run
    for entry in stats["attempt_log"]:
        if entry["success"]:
            continue
        kinds = {t.split("] ", 1)[1].split(" ")[0] for t in lines(rows, entry["attempt"]) if " [fail] " in t}
        assert entry["failure"] in kinds, (entry["failure"], kinds)


def test_collision_lines_list_every_pair(run):
    _, _, rows = run
    longest = max((t for k in ATTEMPTS for t in lines(rows, k) if "collides:" in t), key=lambda t: t.count(" × "))
    assert longest.count(" × ") > 4 and "..." not in longest  # more than the 4 pairs a list used to stop at


def test_the_robot_is_posed_where_the_candidates_put_it(run):
    _, _, rows = run
    k = 18
    base = [r for r in attempt_rows(rows, k) if r.entity == f"/attempts/{k:04d}/robot/base_link"]
    xy = {tuple(round(v, 3) for v in r.values["Transform3D:translation"][:2]) for r in base}
    candidates = [t for t in lines(rows, k) if "] base [tried]" in t]
    wanted = {tuple(round(float(v), 3) for v in re.search(r"xyyaw=\[([^,]+), ([^,]+),", t).groups()) for t in candidates}
    assert len(xy) > 10 and wanted <= xy  # every base candidate tried is drawn, none at the origin
    highlight = [r for r in attempt_rows(rows, k) if r.entity == f"/attempts/{k:04d}/highlight"]
    assert any("Boxes3D:half_sizes" in r.values for r in highlight)


def test_candidate_bases_are_coloured_and_labelled(run):
    _, _, rows = run
    pts = [r for r in attempt_rows(rows, 18) if r.entity == "/attempts/0018/phase0/candidate_bases"]
    last = pts[-1].values
    labels = last["Points3D:labels"]
    assert labels[0].startswith("#0 source stance") and all(label.startswith(f"#{i} ") for i, label in enumerate(labels))
    assert any("base_ik: arm_collision" in label for label in labels)
    red = [c for c in last["Points3D:colors"] if (c >> 24) > 200 and ((c >> 16) & 255) < 60]  # 0xRRGGBBAA
    assert len(red) == len(labels)  # attempt 18 found a plan from none of them


def test_explain_prints_the_same_summary(run):
    out, stats, _ = run
    proc = subprocess.run([sys.executable, "-m", "momagen.explain", str(out), "--attempt", "18"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    tally = stats["attempt_log"][1]["tally"]
    assert "attempt 18: base_ik in phase 0" in proc.stdout and tally_text(tally) in proc.stdout
    assert f"{tally['failures']} failure lines" in proc.stdout and "[p0 #0 " in proc.stdout
    bad = subprocess.run([sys.executable, "-m", "momagen.explain", str(out), "--attempt", "99"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "attempt 99 is not in" in bad.stderr and "Traceback" not in bad.stderr


def test_two_worker_processes_record_the_same_search(run, tmp_path):
    # Each worker logs its attempts where it runs them; the writer replays the logs in attempt order.
    out, _, rows = run
    out2, _, rows2 = recorded_run(tmp_path / "two_workers", "--workers", "2")

    def content(rs):  # everything but the recording's start time
        return sorted((r.entity, sorted(r.times.items()), repr(sorted(r.values.items())))
                      for r in rs if r.entity != "/__properties")
    assert content(rows2) == content(rows)
    assert sorted(blueprint_views(out2 / "search.rrd")) == sorted(blueprint_views(out / "search.rrd"))
