"""``python -m momagen.explain DIR [--attempt K] [--all-lines]``: why each attempt of a run failed, in the terminal.

``DIR`` is a ``python -m momagen.search --out`` folder. From ``DIR/stats.json`` it prints one line
per attempt (class, phase, reason) and the tally of its failures by cause (the same summary as the
recording's per-attempt tab); with ``--attempt K`` the full summary of attempt K and, when the run
was made with ``--rerun``, its failure lines read back from ``DIR/search.rrd`` grouped by base
candidate (``--all-lines``: every line, not the first of each candidate).
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

from momagen.errors import MomagenError
from momagen.io.rerun_read import read_rows
from momagen.tamp.tree import tally_text


def load_stats(folder: Path) -> dict:
    path = folder / "stats.json"
    if not path.is_file():
        raise MomagenError(f"{path} not found: expected the folder of a `python -m momagen.search --out DIR` run")
    try:
        stats = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise MomagenError(f"{path} is not valid JSON ({exc}); the run may still be writing it") from None
    if "attempt_log" not in stats:
        raise MomagenError(f"{path} has no 'attempt_log': not a stats file of momagen.search")
    return stats


def attempt_line(entry: dict) -> str:
    if entry["success"]:
        verdict = "success"
    else:
        where = "" if entry.get("phase") is None else f" in phase {entry['phase']}"
        verdict = f"{entry['failure']}{where}: {entry['reason']}"
    tally = entry.get("tally") or {}
    return f"attempt {entry['attempt']}: {verdict}" + (f"\n    {tally_text(tally)}" if tally.get("failures") else "")


def failure_lines(recording: Path, attempt: int) -> list[tuple[int, str]]:
    """(search time, text) of attempt ``attempt``'s failure marks in ``recording``, in time order."""
    entity = f"/attempts/{attempt:04d}/failures"
    rows = [r for r in read_rows(recording) if r.entity == entity]
    return sorted((r.times.get("search", 0), str(r.values.get("TextLog:text", ""))) for r in rows)


def explain_attempt(folder: Path, entry: dict, all_lines: bool = False) -> str:
    out = [attempt_line(entry)]
    tally = entry.get("tally") or {}
    if tally.get("causes"):
        out.append("    causes: " + ", ".join(f"{c} {n}" for c, n in tally["causes"].items()))
    if tally.get("bodies"):
        out.append("    colliding bodies: " + ", ".join(f"{b} {n}" for b, n in tally["bodies"].items()))
    recording = folder / "search.rrd"
    if not recording.is_file():
        out.append("    (no search.rrd: run with --rerun for the failure lines)")
        return "\n".join(out)
    lines = failure_lines(recording, int(entry["attempt"]))
    if not lines:
        return "\n".join(out)
    out.append(f"    {len(lines)} failure lines in {recording} (search ticks {lines[0][0]}–{lines[-1][0]}):")
    by_candidate: dict[str, list[str]] = defaultdict(list)
    for _, text in lines:
        by_candidate[text.split("]", 1)[0].rsplit(" n", 1)[0]].append(text)
    for texts in by_candidate.values():
        shown = texts if all_lines else texts[:1]
        for text in shown:
            more = "" if all_lines or len(texts) == 1 else f"   (+{len(texts) - 1} more)"
            out.append(f"      {text}{more}")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m momagen.explain", description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path, help="a momagen.search --out folder")
    parser.add_argument("--attempt", type=int, default=None, help="explain attempt K in full")
    parser.add_argument("--all-lines", action="store_true", help="every failure line, not the first per candidate")
    args = parser.parse_args(argv)
    stats = load_stats(args.folder)
    log = stats["attempt_log"]
    if args.attempt is not None:
        entry = next((e for e in log if e["attempt"] == args.attempt), None)
        if entry is None:
            known = ", ".join(str(e["attempt"]) for e in log)
            raise MomagenError(f"attempt {args.attempt} is not in {args.folder / 'stats.json'} (attempts: {known})")
        print(explain_attempt(args.folder, entry, args.all_lines))
        return 0
    print(f"{stats['task']} {stats['level']} {stats['method']} seed {stats['seed']}: "
          f"{stats['successes']}/{stats['attempts']} successful")
    for entry in log:
        print(attempt_line(entry))
    return 0
