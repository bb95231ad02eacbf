"""Each constraint alone, and methods as sets of constraints (the paper's Table 1)."""

from __future__ import annotations

import numpy as np
import pytest

from momagen.errors import UnknownNameError
from momagen.planning.kinematics import IKResult
from momagen.tamp.constraints import (
    CONSTRAINTS,
    BimanualTiming,
    CollisionFree,
    KinematicFeasibility,
    Reachability,
    Retraction,
    TaskSuccess,
    VisibilityManipulating,
    VisibilityNavigating,
    make_constraint,
)
from momagen.tamp.methods import METHODS, get_method
from momagen.world.robot import load_robot


def ik(success: bool, reason: str = "converged") -> IKResult:
    return IKResult(success, np.zeros(23), 0.0 if success else 0.01, 0.0, 10, 0, reason)


def test_hard_constraints_check_and_explain():
    spec = load_robot("r1")
    q = spec.keyframe_q("untucked")
    assert KinematicFeasibility().check(spec, q)
    q_bad = q.copy()
    q_bad[spec.group_indices("torso")[0]] = 5.0
    verdict = KinematicFeasibility().check(spec, q_bad)
    assert not verdict and "torso_joint1" in verdict.reason
    path = np.stack([q, q, q_bad])
    verdict = CollisionFree().check(lambda x: x[3] > 2.0, path)
    assert not verdict and "configuration 2 of 3" in verdict.reason
    assert CollisionFree().check(lambda x: False, path)
    assert Reachability().check({"left": ik(True), "right": ik(True)})
    verdict = Reachability().check({"left": ik(True), "right": ik(False, "beyond reach 0.64 m")})
    assert not verdict and "right arm" in verdict.reason and "beyond reach" in verdict.reason
    assert BimanualTiming().check({"left": 10, "right": 10})
    assert not BimanualTiming().check({"left": 10, "right": 12})
    assert VisibilityManipulating(0.3).check(0.5)
    verdict = VisibilityManipulating(0.3).check(0.1)
    assert not verdict and "10%" in verdict.reason
    assert TaskSuccess().check(True, "")
    assert "cup" in TaskSuccess().check(False, "cup rose 0.02 m").reason


def test_soft_constraints_score_in_unit_interval():
    assert VisibilityNavigating().score(np.array([True, True, False, False])) == pytest.approx(0.5)
    assert VisibilityNavigating().score(np.array([], bool)) == 0.0
    assert Retraction().score(True) == 0.0 and Retraction().score(False) == 1.0
    assert {c.name for c in CONSTRAINTS.values() if not c.hard} == {"visibility_navigating", "retraction"}


def test_methods_are_constraint_sets():
    full = get_method("momagen")
    assert set(full.constraints) == set(CONSTRAINTS)
    assert not get_method("momagen_no_soft_vis").has("visibility_navigating")
    assert get_method("momagen_no_soft_vis").has("visibility_manipulating")
    assert not get_method("momagen_no_hard_vis").has("visibility_manipulating")
    no_vis = get_method("momagen_no_vis")
    assert not no_vis.has("visibility_navigating") and not no_vis.has("visibility_manipulating")
    assert no_vis.table_row()["reachability"] == "hard" and no_vis.table_row()["visibility_navigating"] == "-"
    assert full.table_row()["retraction"] == "soft"
    with pytest.raises(UnknownNameError, match="momagen_no_vis"):
        get_method("magic")
    with pytest.raises(UnknownNameError, match="collision_free"):
        make_constraint("telepathy")
    assert len(METHODS) >= 4
