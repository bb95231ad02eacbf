"""The search tree of one attempt: nodes, budgets, timing by component, and what failed where.

The search composes samplers; this is the one place that owns budgets, statistics and logging, so
samplers stay plain generators. Nodes live in a networkx ``DiGraph`` (kept per attempt): each has a
``kind`` (phase, gate, base, base_ik, torso, arm_ik, base_plan, arm_plan, execute, ...), the sampled
``values``, an ``outcome`` (``tried`` while it is being tried, then ``ok``, ``fail`` or ``kept``), a
``reason``, a ``cause`` when it failed (a rejection stage such as ``arm_collision``, else its kind)
with the colliding ``pairs``, the configuration ``q`` it puts the robot in (or None), and the
``phase`` and base candidate ``cand`` (its rank in the phase, None outside a candidate) it belongs
to. A :class:`~.search_log.SearchLog` (rerun) gets every node as it is added and every outcome.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import networkx as nx

COMPONENTS = ("base_sampling", "base_planning", "arm_ik", "arm_planning", "simulation", "other")
PARTS = ("simulation_kept", "simulation_abandoned", "replay_check", "renders", "planning_base", "planning_arm",
         "collision_checks", "rest")
"""An attempt's wall time in parts that add up to it: the recorded steps of the demo kept
(``simulation_kept``), every other simulated step (branches backed out of, failed attempts), the
replay audit's open-loop re-run (``replay_check``, the part's old name kept for stats.json
readers), the renders (the search's and the navigation-visibility metric's), base and arm planning (sampling,
IK, OMPL) without the collision checks inside them, the collision checks, and the rest (scene
sampling and loading, saves and restores, bookkeeping)."""
FAILURES = ("base_sampling", "base_ik", "base_plan", "arm_ik", "arm_plan", "arm_other", "execution",
            "execution_collision", "disturbed_scene", "held_object_lost", "task_not_satisfied", "timeout")


CAUSE_LABELS = {
    "arm_ik": "IK residual", "arm_collision": "collision", "contact_ik": "contact pose IK",
    "contact_collision": "contact pose collision", "torso": "target hidden", "gate": "target hidden",
    "base_plan": "no base path", "arm_plan": "no arm path", "arm_other": "arm start or goal invalid",
    "drive_pose": "no path to the driving pose", "execute": "contact replay", "retract": "retraction",
    "bimanual_timing": "bimanual timing", "task_success": "task not satisfied", "held_objects": "held object lost",
    "interpolation": "task-space approach off its line", "disturbed_scene": "knocked a body",
    "execution_collision": "robot pressed on a body",
}
"""Tally labels of failure causes (a rejection stage of :mod:`.samplers`, else the failing node's kind)."""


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
    log: Any = None  # momagen.tamp.search_log.SearchLog or None
    graph: nx.DiGraph = field(default_factory=nx.DiGraph)
    seconds: dict[str, float] = field(default_factory=lambda: dict.fromkeys(COMPONENTS, 0.0))
    nested_clock: Any = None  # () -> s spent so far in work timed on its own (collision checks, renders)
    nested: dict[str, float] = field(default_factory=lambda: dict.fromkeys(COMPONENTS, 0.0))
    rejections: Counter = field(default_factory=Counter)
    failure: Failure | None = None
    started: float = field(default_factory=time.perf_counter)

    def __post_init__(self) -> None:
        self.graph.add_node(0, kind="root", values={}, outcome="ok", reason="", t=0.0, phase=None, cand=None, q=None,
                            cause=None, pairs=(), logged=False, id=0)

    @property
    def elapsed_s(self) -> float:
        return time.perf_counter() - self.started

    def add(self, parent: int, kind: str, values: dict[str, Any] | None = None, outcome: str = "tried",
            reason: str = "", *, q: Any = None, cause: str | None = None, pairs: tuple = ()) -> int:
        """A new node under ``parent``; raises :class:`BudgetExceeded` past the budgets. A node whose
        outcome is not known yet is ``tried``; :meth:`set_outcome` decides it later."""
        node = self.graph.number_of_nodes()
        up = self.graph.nodes[parent]
        phase = (values or {}).get("phase", up["phase"])
        cand = sum(1 for c in self.graph.successors(parent) if self.graph.nodes[c]["kind"] == "base") \
            if kind == "base" else up["cand"]
        self.graph.add_node(node, kind=kind, values=values or {}, outcome=outcome, reason=reason, t=self.elapsed_s,
                            phase=phase, cand=cand, q=None if q is None else q.copy(),
                            cause=(cause or kind) if outcome == "fail" else None, pairs=tuple(pairs), logged=True,
                            id=node)
        self.graph.add_edge(parent, node)
        if self.log is not None:
            self.log.node(self, node)
        if node > self.max_nodes:
            raise BudgetExceeded(f"node budget of {self.max_nodes} exhausted")
        if self.elapsed_s > self.max_seconds:
            raise BudgetExceeded(f"time budget of {self.max_seconds:.0f} s exhausted")
        return node

    def set_outcome(self, node: int, outcome: str, reason: str = "", *, cause: str | None = None, log: bool = True) -> None:
        """Decide a ``tried`` node; ``log`` False keeps it off the text log (base candidates and
        phases, whose failures are their children's)."""
        data = self.graph.nodes[node]
        data.update(outcome=outcome, reason=reason, cause=(cause or data["kind"]) if outcome == "fail" else None,
                    logged=log)
        if self.log is not None:
            self.log.outcome(self, node, logged=log)

    def failed_leaves(self) -> list[int]:
        """The nodes that failed on their own (every ``fail`` line of the log), in order."""
        return [n for n, d in self.graph.nodes(data=True) if d["outcome"] == "fail" and d["logged"]]

    def fail(self, kind: str, phase: int, reason: str, step: int = 0) -> None:
        """Remember a failure; the attempt reports the one reached furthest into the task."""
        if self.failure is None or (phase, step) >= (self.failure.phase, self.failure.step):
            self.failure = Failure(kind, phase, reason, step)

    @contextmanager
    def timed(self, component: str) -> Iterator[None]:
        """Add the block's wall time to ``seconds[component]`` and the part of it that ``nested_clock``
        counts to ``nested[component]``."""
        t0 = time.perf_counter()
        n0 = self.nested_clock() if self.nested_clock is not None else 0.0
        try:
            yield
        finally:
            self.seconds[component] += time.perf_counter() - t0
            if self.nested_clock is not None:
                self.nested[component] += self.nested_clock() - n0

    def tally(self, scene_bodies: Iterable[str]) -> dict[str, Any]:
        """What the attempt's failures were, counted: ``failures`` (the number of ``fail`` lines),
        ``causes`` (label -> count, most frequent first, labels from :data:`CAUSE_LABELS`),
        ``bodies`` (scene body -> how many failures it collided in) and ``bodies_by_cause``."""
        names = set(scene_bodies)
        causes: Counter = Counter()
        bodies: Counter = Counter()
        where: dict[str, Counter] = {}
        for d in (self.graph.nodes[n] for n in self.failed_leaves()):
            label = CAUSE_LABELS.get(d["cause"], d["cause"])
            causes[label] += 1
            hit = list(dict.fromkeys(x for p in d["pairs"] for x in p if x in names))
            bodies.update(hit)
            where.setdefault(label, Counter()).update(hit)
        return {"failures": sum(causes.values()), "causes": dict(causes.most_common()),
                "bodies": dict(bodies.most_common()),
                "bodies_by_cause": {c: dict(w.most_common()) for c, w in where.items() if w}}

    def summary(self) -> dict[str, Any]:
        kinds = Counter(d["kind"] for _, d in self.graph.nodes(data=True))
        return {"nodes": self.graph.number_of_nodes(), "by_kind": dict(kinds), "rejections": dict(self.rejections),
                "seconds": {k: round(v, 4) for k, v in self.seconds.items()}}


def tally_text(tally: dict[str, Any], most: int = 4) -> str:
    """``88 failures: 61 collision (dining_table, clutter_0, ...), 25 IK residual, 2 contact pose collision
    (dining_table)``: a :meth:`SearchTree.tally` on one line, the bodies of each collision cause named."""
    if not tally.get("failures"):
        return "no failures"
    parts = []
    for label, n in tally["causes"].items():
        bodies = list(tally.get("bodies_by_cause", {}).get(label, {}))
        where = f" ({', '.join(bodies[:most])}{', …' if len(bodies) > most else ''})" if bodies else ""
        parts.append(f"{n} {label}{where}")
    return f"{tally['failures']} failures: " + ", ".join(parts)
