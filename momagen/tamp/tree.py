"""The search tree of one attempt: nodes, budgets, timing by component, and what failed where.

The search composes samplers; this is the one place that owns budgets, statistics and logging, so
samplers stay plain generators. Nodes live in a networkx ``DiGraph`` (kept per attempt): each has a
``kind`` (phase, base, torso, arm_ik, base_plan, arm_plan, execute, ...), the sampled ``values``, an
``outcome`` (ok / fail / pruned) and a ``reason``. A recorder (rerun) gets every node on the
``search`` timeline.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import networkx as nx

COMPONENTS = ("base_sampling", "base_planning", "arm_ik", "arm_planning", "simulation", "other")
FAILURES = ("base_sampling", "base_ik", "base_plan", "arm_ik", "arm_plan", "arm_other", "execution",
            "held_object_lost", "task_not_satisfied", "timeout")


class BudgetExceeded(Exception):
    """Raised inside an attempt when its node or time budget runs out (classified ``timeout``)."""


@dataclass
class Failure:
    """The most advanced failure of an attempt: class (one of FAILURES), phase index and reason."""

    kind: str
    phase: int
    reason: str
    step: int = 0


@dataclass
class SearchTree:
    max_nodes: int
    max_seconds: float
    recorder: Any = None  # momagen.io.rerun_log.Recorder or None
    entity: str = "attempt"
    graph: nx.DiGraph = field(default_factory=nx.DiGraph)
    seconds: dict[str, float] = field(default_factory=lambda: dict.fromkeys(COMPONENTS, 0.0))
    rejections: Counter = field(default_factory=Counter)
    failure: Failure | None = None
    started: float = field(default_factory=time.perf_counter)

    def __post_init__(self) -> None:
        self.graph.add_node(0, kind="root", values={}, outcome="ok", reason="", t=0.0)

    @property
    def elapsed_s(self) -> float:
        return time.perf_counter() - self.started

    def add(self, parent: int, kind: str, values: dict[str, Any] | None = None, outcome: str = "ok",
            reason: str = "") -> int:
        """A new node under ``parent``; raises :class:`BudgetExceeded` past the budgets."""
        node = self.graph.number_of_nodes()
        self.graph.add_node(node, kind=kind, values=values or {}, outcome=outcome, reason=reason, t=self.elapsed_s)
        self.graph.add_edge(parent, node)
        if self.recorder is not None:
            self.recorder.set_time("search", node)
            text = f"{kind} [{outcome}] {reason} {_short(values)}".strip()
            self.recorder.log_text(f"{self.entity}/search", text, level="INFO" if outcome == "ok" else "WARN")
        if node > self.max_nodes:
            raise BudgetExceeded(f"node budget of {self.max_nodes} exhausted")
        if self.elapsed_s > self.max_seconds:
            raise BudgetExceeded(f"time budget of {self.max_seconds:.0f} s exhausted")
        return node

    def set_outcome(self, node: int, outcome: str, reason: str = "") -> None:
        self.graph.nodes[node].update(outcome=outcome, reason=reason)
        if self.recorder is not None and outcome != "ok":
            self.recorder.log_text(f"{self.entity}/search", f"{self.graph.nodes[node]['kind']} [{outcome}] {reason}",
                                   level="WARN")

    def fail(self, kind: str, phase: int, reason: str, step: int = 0) -> None:
        """Remember a failure; the attempt reports the one reached furthest into the task."""
        if self.failure is None or (phase, step) >= (self.failure.phase, self.failure.step):
            self.failure = Failure(kind, phase, reason, step)

    @contextmanager
    def timed(self, component: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[component] += time.perf_counter() - t0

    def summary(self) -> dict[str, Any]:
        kinds = Counter(d["kind"] for _, d in self.graph.nodes(data=True))
        return {"nodes": self.graph.number_of_nodes(), "by_kind": dict(kinds), "rejections": dict(self.rejections),
                "seconds": {k: round(v, 4) for k, v in self.seconds.items()}}


def _short(values: dict[str, Any] | None) -> str:
    if not values:
        return ""
    parts = []
    for k, v in values.items():
        if isinstance(v, float):
            parts.append(f"{k}={v:.3f}")
        elif isinstance(v, (list, tuple)) and v and all(isinstance(x, float) for x in v):
            parts.append(f"{k}=[{', '.join(f'{x:.3f}' for x in v)}]")
        else:
            parts.append(f"{k}={v}")
    return " ".join(parts)
