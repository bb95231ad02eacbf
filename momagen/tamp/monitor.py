"""The execution monitor: what the planning world cannot promise, checked in the simulator every step.

The planner avoids collisions in its own world; the simulator is where the arm actually meets the
furniture and the clutter. Every control step :class:`ExecutionMonitor` raises
:class:`ExecutionFailed`

* ``execution_collision`` when the robot presses on furniture, a wall or a task object other than
  what its grippers hold and the phase's annotated objects (each arm's ``object_ref`` and
  ``attached_obj``) with a normal force above ``collision_force_n`` (the link pair, the force and
  the step in the reason); the floor is free;
* ``disturbed_scene`` when a body that is neither a task object nor static (D2's clutter and floor
  obstacles) has moved more than :data:`DISTURB_M` from where it stood when the attempt started.
  Those bodies are judged by where they end up, not by contact: brushing a bottle without moving
  it is harmless, knocking it over is not.

The search catches either like any failed execution: the plan is backed out of (its state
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

    def __init__(self, kind: str, reason: str, bodies: tuple[str, ...] = (), pairs: tuple[tuple[str, str], ...] = ()) -> None:
        super().__init__(reason)
        self.kind, self.reason, self.bodies = kind, reason, bodies
        self.pairs = pairs or tuple(("robot", b) for b in bodies)


class ExecutionMonitor:
    """Watches ``names`` (bodies the task does not move) in ``backend`` from their poses now, and the
    robot's contacts with everything but ``free`` bodies (the floor) and the phase's :meth:`allow`-ed ones."""

    def __init__(self, backend: SimBackend, names: list[str], free: set[str], collision_force_n: float) -> None:
        self.backend, self.names, self.free, self.force_n = backend, list(names), set(free), collision_force_n
        self.rest = {n: backend.object_pose(n)[:3, 3].copy() for n in self.names}
        self.allowed: set[str] = set()

    def allow(self, bodies: set[str]) -> None:
        """The bodies the robot may touch in the phase now executing (its annotated objects)."""
        self.allowed = set(bodies)

    def check(self, step: int) -> None:
        """Raise :class:`ExecutionFailed` on a forceful contact with a body not allowed, or if a
        watched body moved more than :data:`DISTURB_M`."""
        backend = self.backend
        robot = backend.robot
        held = {h for h in (backend.held_object(s) for s in robot.arms) if h is not None}
        ok = self.free | self.allowed | held | set(self.names)
        hits = [c for c in backend.contacts(body_a=robot.name) if c.body_b not in ok and c.normal_force > self.force_n]
        if hits:
            worst = max(hits, key=lambda c: c.normal_force)
            pairs = sorted({(c.link_a, c.body_b) for c in hits})
            raise ExecutionFailed("execution_collision", f"{worst.link_a} × {worst.body_b} pressed with "
                                                         f"{worst.normal_force:.1f} N (> {self.force_n:g} N) at step {step}"
                                                         f" (touching: {', '.join(f'{a} × {b}' for a, b in pairs)})",
                                  tuple(dict.fromkeys(c.body_b for c in hits)), tuple(pairs))
        for name in self.names:
            moved = float(np.linalg.norm(self.backend.object_pose(name)[:3, 3] - self.rest[name]))
            if moved > DISTURB_M:
                raise ExecutionFailed("disturbed_scene", f"{name} was moved {moved:.3f} m (> {DISTURB_M} m) at step "
                                                         f"{step}", (name,))
