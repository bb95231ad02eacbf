"""The constraints of the paper's formulation (its equation 1 and Table 1), one small object each.

Hard constraints *check* a candidate and return a :class:`Verdict` with the reason when violated;
soft constraints *score* one (a cost in [0, 1], 0 best) and, when part of a method, switch on the
behaviour that lowers that cost (look at the target while driving; retract before driving).

==========================  ====  ==============================================================
constraint                  kind  what it checks or scores
==========================  ====  ==============================================================
task_success                hard  the task's success predicate holds at the end
kinematic_feasibility       hard  every commanded configuration is within the joint limits
collision_free              hard  configurations and paths are collision-free in the planning world
bimanual_timing             hard  arms acting in one phase start their contact segment together
reachability                hard  IK reaches the pregrasp and the sampled contact poses
visibility_manipulating     hard  the target is in the eyes frustum and unoccluded at arrival
visibility_navigating       soft  fraction of navigation frames without the target in view
retraction                  soft  1 if the arms could not retract to a compact pose before driving
==========================  ====  ==============================================================
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from momagen.errors import UnknownNameError
from momagen.planning.kinematics import IKResult
from momagen.world.robot import RobotSpec


@dataclass(frozen=True)
class Verdict:
    ok: bool
    reason: str = ""

    def __bool__(self) -> bool:
        return self.ok


OK = Verdict(True)


@dataclass(frozen=True)
class TaskSuccess:
    name = "task_success"
    hard = True

    def check(self, success: bool, reason: str) -> Verdict:
        return OK if success else Verdict(False, f"task not satisfied: {reason}")


@dataclass(frozen=True)
class KinematicFeasibility:
    name = "kinematic_feasibility"
    hard = True
    tolerance: float = 1e-6

    def check(self, spec: RobotSpec, q: np.ndarray, indices: np.ndarray | None = None) -> Verdict:
        """``indices``: the joints to check (default all), e.g. those a motion commands."""
        lo, hi = spec.limits()
        mask = (q < lo - self.tolerance) | (q > hi + self.tolerance)
        if indices is not None:
            keep = np.zeros_like(mask)
            keep[indices] = True
            mask &= keep
        bad = np.flatnonzero(mask)
        if bad.size:
            j = spec.joint_names[bad[0]]
            return Verdict(False, f"joint {j} at {q[bad[0]]:.3f} outside [{lo[bad[0]]:.3f}, {hi[bad[0]]:.3f}]")
        return OK


@dataclass(frozen=True)
class CollisionFree:
    name = "collision_free"
    hard = True

    def check(self, in_collision: Callable[[np.ndarray], bool], qs: np.ndarray, describe=None) -> Verdict:
        for k, q in enumerate(np.atleast_2d(qs)):
            if in_collision(q):
                detail = f": {describe(q)}" if describe else ""
                return Verdict(False, f"configuration {k} of {len(np.atleast_2d(qs))} in collision{detail}")
        return OK


@dataclass(frozen=True)
class BimanualTiming:
    name = "bimanual_timing"
    hard = True

    def check(self, contact_start_steps: Mapping[str, int]) -> Verdict:
        steps = set(contact_start_steps.values())
        if len(steps) > 1:
            return Verdict(False, f"arms start contact at different steps {dict(contact_start_steps)}")
        return OK


@dataclass(frozen=True)
class Reachability:
    name = "reachability"
    hard = True

    def check(self, results: Mapping[str, IKResult]) -> Verdict:
        for side, r in results.items():
            if not r.success:
                return Verdict(False, f"{side} arm: {r.reason}")
        return OK


@dataclass(frozen=True)
class VisibilityManipulating:
    name = "visibility_manipulating"
    hard = True
    threshold: float = 0.3

    def check(self, visible_fraction: float) -> Verdict:
        if visible_fraction < self.threshold:
            return Verdict(False, f"target {visible_fraction:.0%} visible from the eyes, below {self.threshold:.0%}")
        return OK


@dataclass(frozen=True)
class VisibilityNavigating:
    name = "visibility_navigating"
    hard = False

    def score(self, visible_frames: np.ndarray) -> float:
        return float(1.0 - np.mean(visible_frames)) if len(visible_frames) else 0.0


@dataclass(frozen=True)
class Retraction:
    name = "retraction"
    hard = False

    def score(self, retracted: bool) -> float:
        return 0.0 if retracted else 1.0


CONSTRAINTS = {c.name: c for c in (TaskSuccess, KinematicFeasibility, CollisionFree, BimanualTiming, Reachability,
                                   VisibilityManipulating, VisibilityNavigating, Retraction)}


def make_constraint(name: str, **params):
    if name not in CONSTRAINTS:
        raise UnknownNameError("constraint", name, CONSTRAINTS)
    return CONSTRAINTS[name](**params)
