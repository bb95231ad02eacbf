"""A generation *method* is a named set of constraints plus strategies.

The baselines and ablations of the paper are configurations of the one search, not copies of it:
dropping ``visibility_navigating`` stops the torso from aiming the eyes while driving; dropping
``visibility_manipulating`` accepts arrival poses from which the target is hidden.
"""

from __future__ import annotations

from dataclasses import dataclass

from momagen.errors import UnknownNameError
from momagen.tamp.constraints import CONSTRAINTS

ALL = tuple(CONSTRAINTS)


@dataclass(frozen=True)
class Method:
    """Strategies beyond the constraint set (MimicGen-style base replay, task-space arm
    interpolation) come with the baselines; every method here samples bases and plans arms."""

    name: str
    description: str
    constraints: tuple[str, ...]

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
