"""A generation *method* is a named set of constraints plus two strategies.

The baselines and ablations of the paper are configurations of the one search, not copies of it:
dropping ``visibility_navigating`` stops the torso from aiming the eyes while driving; dropping
``visibility_manipulating`` accepts arrival poses from which the target is hidden; dropping
``bimanual_timing`` makes the arms of a phase act one after the other (single-arm treatment);
dropping ``kinematic_feasibility`` skips the IK certificate of the approach and ``collision_free``
its collision checks. The strategies say where the base goes (``sample``: MoMaGen's search over
base poses; ``replay``: the source demo's base and torso trajectory replayed open loop, as MimicGen
would) and how an arm reaches its first contact pose (``plan``: OMPL joint-space path to an IK
solution; ``interpolate``: straight task-space line at ``config.interpolation_step_m`` per step).
"""

from __future__ import annotations

from dataclasses import dataclass

from momagen.errors import UnknownNameError
from momagen.tamp.constraints import CONSTRAINTS

ALL = tuple(CONSTRAINTS)


BASE_STRATEGIES = ("sample", "replay")
APPROACH_STRATEGIES = ("plan", "interpolate")


@dataclass(frozen=True)
class Method:
    name: str
    description: str
    constraints: tuple[str, ...]
    base: str = "sample"
    approach: str = "plan"

    def has(self, constraint: str) -> bool:
        return constraint in self.constraints

    def table_row(self) -> dict[str, str]:
        """This method's row of the paper's Table 1: hard/soft/- per constraint."""
        return {c: ("hard" if CONSTRAINTS[c].hard else "soft") if c in self.constraints else "-" for c in ALL}


METHODS: dict[str, Method] = {}


def register_method(method: Method) -> Method:
    unknown = set(method.constraints) - set(CONSTRAINTS)
    if unknown:
        raise UnknownNameError("constraint", sorted(unknown)[0], CONSTRAINTS)
    if method.base not in BASE_STRATEGIES:
        raise UnknownNameError("base strategy", method.base, BASE_STRATEGIES)
    if method.approach not in APPROACH_STRATEGIES:
        raise UnknownNameError("approach strategy", method.approach, APPROACH_STRATEGIES)
    if method.approach == "plan" and not {"kinematic_feasibility", "collision_free"} <= set(method.constraints):
        raise ValueError(f"method {method.name}: planning the approach needs kinematic_feasibility and collision_free")
    METHODS[method.name] = method
    return method


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise UnknownNameError("method", name, METHODS)
    return METHODS[name]


def _without(*names: str) -> tuple[str, ...]:
    return tuple(c for c in ALL if c not in names)


register_method(Method("momagen", "full MoMaGen: every hard and soft constraint", ALL))
register_method(Method("momagen_no_soft_vis", "MoMaGen without looking at the target while driving",
                       _without("visibility_navigating")))
register_method(Method("momagen_no_hard_vis", "MoMaGen without requiring the target in view at arrival",
                       _without("visibility_manipulating")))
register_method(Method("momagen_no_vis", "MoMaGen without either visibility constraint",
                       _without("visibility_navigating", "visibility_manipulating")))
# The baselines of the paper's section 4.3 (its Table 1 lists their constraints), each given the
# source demo's base trajectory replayed open loop.
register_method(Method("skillmimicgen", "SkillMimicGen: source base replayed, arm planned to the pregrasp, contact replayed",
                       ("task_success", "kinematic_feasibility", "collision_free"), base="replay", approach="plan"))
register_method(Method("dexmimicgen", "DexMimicGen: source base replayed, arm interpolated in task space, arms in sync",
                       ("task_success", "bimanual_timing"), base="replay", approach="interpolate"))
register_method(Method("mimicgen", "MimicGen: source base replayed, arm interpolated in task space, one arm at a time",
                       ("task_success",), base="replay", approach="interpolate"))
