"""Which code made an output: the git commit recorded in every ``stats.json`` (and so in every
experiment cell), so that a report can refuse to compare numbers measured with different code."""

from __future__ import annotations

import subprocess
from pathlib import Path

NOT_RECORDED = "not recorded"


def code_commit() -> str:
    """The git commit of the momagen checkout that runs (12 hex digits, ``-dirty`` with uncommitted
    changes to tracked files), or ``"not a git checkout"``: which code a measurement comes from."""
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"], capture_output=True,
                              text=True, timeout=10)
        if head.returncode != 0:
            return "not a git checkout"
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "not a git checkout"
    return head.stdout.strip() + ("-dirty" if dirty else "")


def combined_commits(commits: list[str]) -> str:
    """One commit if all of ``commits`` are the same, else all of them joined by `` + `` (a run or
    cell made with several versions of the code, which the report refuses)."""
    return " + ".join(dict.fromkeys(c for part in commits for c in part.split(" + ")))
