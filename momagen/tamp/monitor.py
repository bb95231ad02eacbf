"""The execution monitor: what the planning world cannot promise, checked in the simulator every step.

The planner avoids collisions in its own world; the simulator is where the robot actually meets
the furniture and the clutter (tracking lags the command, held objects swing, bodies settle).
Every control step :class:`ExecutionMonitor` raises :class:`ExecutionFailed`

* ``execution_collision``: a robot link pressed on a body the phase does not touch on purpose (not
  an object the phase's arms reach for or hold) with a normal force
  above :data:`COLLISION_N`, the link pair, force and step in the reason;
* ``disturbed_scene``: a body that is neither a task object nor static (D2's clutter and floor
  obstacles) moved more than :data:`DISTURB_M` from where it stood when the attempt started.

The search catches it like any failed execution: the plan is backed out of (its state restored)
and the next one is tried.
"""

from __future__ import annotations

import numpy as np

from momagen.sim_backends import SimBackend

DISTURB_M = 0.02
"""A non-task body whose origin moved farther than this (m) was knocked by the robot (or by what it holds)."""

COLLISION_N = 20.0
"""A robot link pressing on a body it should not touch harder than this (N, normal force of one
contact point in the last physics step) collides with it: about the contact force at which a
collaborative arm's default collision detection stops it (a Franka's is 20 N). Below it are
brushes that move nothing; measured over 49 generation attempts of the four tasks: at most 14 N (a
finger on the shelf board as it set a plate down, put_dishes_away D2) and 1.1 N (a gripper on D2
clutter), where a base that drove into a table pressed 5 kN."""


class ExecutionFailed(Exception):
    """An execution broke a condition the plan relied on: ``kind`` (a failure class), ``reason``,
    and the ``pairs`` involved (``(robot link, body)`` for a collision, ``("robot", body)`` for a
    knocked body)."""

    def __init__(self, kind: str, reason: str, pairs: tuple[tuple[str, str], ...] = ()) -> None:
        super().__init__(reason)
        self.kind, self.reason, self.pairs = kind, reason, pairs

    @property
    def bodies(self) -> tuple[str, ...]:
        return tuple(b for _, b in self.pairs)


class ExecutionMonitor:
    """Watches, in ``backend``, ``names`` (bodies the task does not move) from their poses now, and
    the robot's contacts with everything but :attr:`allowed` (the base is driven kinematically
    above the floor: it touches nothing)."""

    def __init__(self, backend: SimBackend, names: list[str]) -> None:
        self.backend, self.names = backend, list(names)
        self.rest = {n: backend.object_pose(n)[:3, 3].copy() for n in self.names}
        self.robot = backend.robot.name
        self.allowed: set[str] = set()
        """Bodies the robot may press on in the phase being executed (set by the search)."""

    def check(self, step: int) -> None:
        """Raise :class:`ExecutionFailed` on a collision above :data:`COLLISION_N` or a watched
        body moved more than :data:`DISTURB_M`."""
        for c in self.backend.contacts(self.robot):
            if c.normal_force <= COLLISION_N or c.body_b in self.allowed or c.body_b == self.robot:
                continue
            raise ExecutionFailed("execution_collision", f"{c.link_a} x {c.body_b} pressed {c.normal_force:.1f} N "
                                                         f"(> {COLLISION_N:g} N) at step {step}", ((c.link_a, c.body_b),))
        for name in self.names:
            moved = float(np.linalg.norm(self.backend.object_pose(name)[:3, 3] - self.rest[name]))
            if moved > DISTURB_M:
                raise ExecutionFailed("disturbed_scene", f"{name} was moved {moved:.3f} m (> {DISTURB_M} m) at step "
                                                         f"{step}", (("robot", name),))
