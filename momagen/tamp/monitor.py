"""The execution monitor: what the planning world cannot promise, checked in the simulator every step.

The planner avoids collisions in its own world; the simulator is where the arm actually meets the
clutter. :class:`ExecutionMonitor` watches the bodies that are neither task objects nor static (D2's
clutter and floor obstacles) and raises :class:`ExecutionFailed` (class ``disturbed_scene``) in the
control step one of them has moved more than :data:`DISTURB_M` from where it stood when the attempt
started. The search catches it like any failed execution: the plan is backed out of (its state
restored) and the next one is tried.
"""

from __future__ import annotations

import numpy as np

from momagen.sim_backends import SimBackend

DISTURB_M = 0.02
"""A non-task body whose origin moved farther than this (m) was knocked by the robot (or by what it holds)."""


class ExecutionFailed(Exception):
    """An execution broke a condition the plan relied on: ``kind`` (a failure class), ``reason``,
    and the ``bodies`` involved."""

    def __init__(self, kind: str, reason: str, bodies: tuple[str, ...] = ()) -> None:
        super().__init__(reason)
        self.kind, self.reason, self.bodies = kind, reason, bodies


class ExecutionMonitor:
    """Watches ``names`` (bodies the task does not move) in ``backend`` from their poses now."""

    def __init__(self, backend: SimBackend, names: list[str]) -> None:
        self.backend, self.names = backend, list(names)
        self.rest = {n: backend.object_pose(n)[:3, 3].copy() for n in self.names}

    def check(self, step: int) -> None:
        """Raise :class:`ExecutionFailed` if a watched body moved more than :data:`DISTURB_M`."""
        for name in self.names:
            moved = float(np.linalg.norm(self.backend.object_pose(name)[:3, 3] - self.rest[name]))
            if moved > DISTURB_M:
                raise ExecutionFailed("disturbed_scene", f"{name} was moved {moved:.3f} m (> {DISTURB_M} m) at step "
                                                         f"{step}", (name,))
