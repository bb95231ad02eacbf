"""A generation run's ``stats.json``: what :class:`RunStats` counts, written atomically after every
attempt, and read back to resume a run (:func:`resume_point`).

The attempt log is the run's journal: an attempt is finished when it is in the log, and its demo
(if it succeeded) is then in the dataset, because the demo is appended and flushed before the log
is replaced. :func:`resume_point` takes the longest prefix of the log whose demos are all in the
dataset; everything after it is run again, which gives the same attempts because attempt ``i`` is
seeded by ``[seed, i]``.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from momagen.errors import MomagenError
from momagen.executors.attempt import WORKER_LOST
from momagen.io.provenance import NOT_RECORDED, code_commit
from momagen.tamp.config import GenerationConfig, audit_summary
from momagen.tamp.generator import AttemptResult
from momagen.tamp.tree import COMPONENTS, FAILURES, PARTS

RUN_FAILURES = (*FAILURES, WORKER_LOST)
@dataclass
class RunStats:
    task: str
    level: str
    method: str
    backend: str
    seed: int
    grasp_mode: str  # "physical" or "assisted": how the backend held objects while generating
    commit: str = field(default_factory=code_commit)  # the code that generated (see code_commit)
    renderer: str = ""  # what rendered the cameras (SimBackend.renderer): visibility is measured on its images
    attempts: int = 0
    successes: int = 0
    failures: Counter = field(default_factory=Counter)
    visibility_per_demo: list[float] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=lambda: dict.fromkeys(COMPONENTS, 0.0))
    parts: dict[str, float] = field(default_factory=lambda: dict.fromkeys(PARTS, 0.0))
    started: float = field(default_factory=time.perf_counter)
    attempt_log: list[dict] = field(default_factory=list)
    earlier_s: float = 0.0  # process seconds of the sessions this run was resumed from
    audit_rate: float = GenerationConfig.replay_audit  # the share of vouched-for successes the replay audit re-runs

    def add(self, index: int, result: AttemptResult, extra_s: float, visibility_nav: float | None = None,
            audit: dict | None = None) -> None:
        seconds = dict.fromkeys(COMPONENTS, 0.0) | dict(result.seconds)
        seconds["other"] += extra_s
        parts = {k: round(result.parts.get(k, 0.0), 4) for k in PARTS} if result.parts else {}
        self._count(result.success, result.failure, visibility_nav, seconds, parts)
        self.attempt_log.append({"attempt": index, "success": result.success, "failure": result.failure,
                                 "phase": result.failure_phase, "reason": result.reason, "steps": result.steps,
                                 "visibility_nav": visibility_nav, "tally": result.tally,
                                 "seconds": {k: round(v, 3) for k, v in seconds.items()}, "parts": parts,
                                 "audit": audit})

    def _count(self, success: bool, failure: str | None, visibility_nav: float | None,
               seconds: dict[str, float], parts: dict[str, float]) -> None:
        self.attempts += 1
        if success:
            self.successes += 1
            self.visibility_per_demo.append(visibility_nav)  # type: ignore[arg-type]
        else:
            self.failures[failure or "timeout"] += 1
        for k, v in seconds.items():
            self.seconds[k] = self.seconds.get(k, 0.0) + v
        for k, v in parts.items():
            self.parts[k] = self.parts.get(k, 0.0) + v

    def replay_log(self, entries: list[dict]) -> None:
        """Count the attempts of ``entries`` (a previous session's log) as if they had run here."""
        for e in entries:
            self._count(bool(e["success"]), e["failure"], e["visibility_nav"], dict(e.get("seconds", {})),
                        dict(e.get("parts", {})))
            self.attempt_log.append(e)

    def to_dict(self) -> dict:
        total = self.earlier_s + time.perf_counter() - self.started
        vis = self.visibility_per_demo
        failures = {k: self.failures.get(k, 0) for k in FAILURES}
        if self.failures.get(WORKER_LOST):
            failures[WORKER_LOST] = self.failures[WORKER_LOST]
        return {"task": self.task, "level": self.level, "method": self.method, "backend": self.backend,
                "renderer": self.renderer, "grasp_mode": self.grasp_mode, "commit": self.commit,
                "seed": self.seed, "attempts": self.attempts, "successes": self.successes,
                "success_rate": self.successes / self.attempts if self.attempts else 0.0,
                "visibility_nav": {"mean": float(np.mean(vis)) if vis else None, "per_demo": vis},
                "failures": failures, "replay_audit": audit_summary(self.attempt_log, self.audit_rate),
                "time": {"total_s": round(total, 2),
                         "per_success_s": round(total / self.successes, 2) if self.successes else None,
                         "by_component": {k: round(v, 3) for k, v in self.seconds.items()},
                         "by_part": {k: round(v, 3) for k, v in self.parts.items()}},
                "attempt_log": self.attempt_log}


def write_stats(path: Path, stats: RunStats) -> None:
    """Replace ``path`` with the stats in one step: a reader (or a resumed run) sees the old or the new file."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(stats.to_dict(), indent=2))
    os.replace(tmp, path)


@dataclass(frozen=True)
class ResumePoint:
    """Where a resumed run continues: the finished attempts' log entries, the number of demos of
    the dataset they account for, the process seconds already spent and the code they ran."""

    entries: list[dict]
    demos: int
    earlier_s: float
    commit: str | None = None  # the earlier sessions' (None: nothing ran yet)

    def next_attempt(self, first: int) -> int:
        return self.entries[-1]["attempt"] + 1 if self.entries else first


def resume_point(stats_path: Path, demos_in_file: int, first_attempt: int, seed: int) -> ResumePoint:
    """The finished part of the run whose ``stats.json`` is ``stats_path`` and whose dataset holds
    ``demos_in_file`` demos (see the module docstring). The run must have the same seed and first
    attempt as the command that resumes it."""
    if not stats_path.is_file():
        return ResumePoint([], 0, 0.0)
    try:
        stats = json.loads(stats_path.read_text())
        log = list(stats["attempt_log"])
        earlier_s = float(stats["time"]["total_s"])
        run_seed = stats["seed"]
        commit = str(stats.get("commit", NOT_RECORDED))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise MomagenError(f"cannot resume from {stats_path}: it is not the stats.json of a momagen.search run "
                           f"({exc})") from None
    if run_seed != seed:
        raise MomagenError(f"cannot resume {stats_path.parent}: it was generated with --seed {run_seed}, not {seed}")
    indices = [e.get("attempt") for e in log]
    if indices and indices != list(range(first_attempt, first_attempt + len(indices))):
        raise MomagenError(f"cannot resume {stats_path.parent}: its attempts are {indices[0]}..{indices[-1]}, not a "
                           f"run starting at --first-attempt {first_attempt}")
    kept, successes = [], 0
    for entry in log:
        if entry.get("success") and successes + 1 > demos_in_file:
            break  # its demo never reached the dataset: the attempt runs again
        successes += bool(entry.get("success"))
        kept.append(entry)
    done_s = earlier_s if len(kept) == len(log) else sum(
        math.fsum(e.get("seconds", {}).values()) for e in kept)
    return ResumePoint(kept, successes, done_s, commit if kept else None)
