"""Motion planning with OMPL: the base in SE(2), arms (and torso) in joint space, and time laws.

Planners receive a validity function, never the simulator or the collision world (the two
factories :func:`base_validity` and :func:`joint_validity` build such functions from a
:class:`~momagen.planning.collision.CollisionWorld`). Every planner first tries the straight segment from
start to goal, checked at the planning resolution (the common case, and deterministic), and only
then runs OMPL's RRTConnect followed by OMPL's rope shortcut (``PathSimplifier.ropeShortcutPath``:
deterministic, and on the apartment base problem 3-10x cheaper than ``simplifySolution``, which
also overran its time budget by seconds there and is not repeatable when cut short).

Units: base x, y in m and yaw in rad; joints in rad (or m for prismatic joints); times in s.

Determinism: OMPL 2.0.1 exposes ``ou.RNG.setSeed``. It reseeds the generator from which every new
OMPL ``RNG`` instance draws its seed, so calling it right before building a fresh
:class:`og.SimpleSetup` and planner makes RRTConnect and the simplifier repeat exactly for the same
inputs and seed (OMPL logs "random number generation already started" for every reseed after the
first; that message is muted here). Budgets are counts of validity checks, not seconds, so a
search that runs out of budget repeats too; planning from several threads at once shares the one
seed generator.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from momagen.planning.collision import CollisionWorld
from momagen.world.geometry import wrap_angle
from momagen.world.robot import RobotSpec

FAILURES = ("base_plan", "arm_plan", "arm_other")
LIMIT_TOL = 1e-3  # rad or m a start or goal may lie outside its joint limits (then clipped)

ou.setLogLevel(ou.LogLevel.LOG_WARN)


BASE_RESOLUTION_M = 0.02  # base segments are collision checked every 2 cm (or 0.02 rad of heading)


@dataclass(frozen=True)
class PlanResult:
    """Outcome of a planning query.

    ``path`` is (N, d) waypoints from the start to the goal, both included (empty (0, d) on
    failure); linear interpolation between consecutive rows is valid at the planning resolution.
    ``failure`` is one of :data:`FAILURES` on failure and None on success; ``reason`` is readable
    ("direct", "rrtconnect", "start in collision", ...); ``time_s`` is the wall time spent.
    """

    success: bool
    path: np.ndarray
    reason: str
    time_s: float
    failure: str | None = None


def interpolate_check(is_valid: Callable[[np.ndarray], bool], a: np.ndarray, b: np.ndarray, resolution: float,
                      yaw_index: int | None = None) -> bool:
    """Whether every point of the segment a -> b after ``a`` (``b`` included) is valid.

    Points are spaced at most ``resolution`` apart in the Euclidean norm over all coordinates, so no
    coordinate moves more than ``resolution`` between checks; they are visited coarse to fine
    (``b``, the middle, the quarters, ...) to meet a collision early. With ``yaw_index`` that
    coordinate is an angle and the segment turns the short way. ``a`` itself is assumed checked.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    delta = b - a
    if yaw_index is not None:
        delta[yaw_index] = wrap_angle(delta[yaw_index])
    n = max(1, math.ceil(float(np.linalg.norm(delta)) / resolution))
    k = np.arange(1, n)
    order = [n, *k[np.argsort(-(k & -k), kind="stable")].tolist()]  # then by lowest set bit: 1/2, 1/4, ...
    return all(is_valid(a + (i / n) * delta) for i in order)


def plan_base(is_valid_xyyaw: Callable[[float, float, float], bool], start_xyyaw: Sequence[float],
              goal_xyyaw: Sequence[float], bounds_xy: tuple[tuple[float, float], tuple[float, float]],
              max_checks: int = 40_000, rng_seed: int = 0, resolution_m: float = BASE_RESOLUTION_M) -> PlanResult:
    """Plan the base in SE(2) from ``start_xyyaw`` to ``goal_xyyaw`` (m, m, rad).

    ``is_valid_xyyaw(x, y, yaw)`` is True where the robot (in its driving pose, holding what it
    holds) is collision-free; ``bounds_xy`` = ((xmin, xmax), (ymin, ymax)) in m. Segments are
    checked every ``resolution_m`` in the metric |dxy| + |dyaw| (one rad counts as one m, about the
    reach of the retracted robot), so no check step moves more than ``resolution_m`` m or rad. The
    path's yaw column is continuous from the start yaw (not wrapped); its last yaw equals the goal
    yaw modulo 2 pi. Failures are all "base_plan".
    """
    t0 = time.perf_counter()
    start, goal = _vector(start_xyyaw, 3, "start_xyyaw"), _vector(goal_xyyaw, 3, "goal_xyyaw")
    lo, hi = np.array([bounds_xy[0][0], bounds_xy[1][0]], float), np.array([bounds_xy[0][1], bounds_xy[1][1]], float)

    def valid(p: np.ndarray) -> bool:
        return bool(is_valid_xyyaw(float(p[0]), float(p[1]), float(p[2])))

    for name, p in (("start", start), ("goal", goal)):
        if np.any(p[:2] < lo) or np.any(p[:2] > hi):
            return _fail("base_plan", f"{name} ({p[0]:.3f}, {p[1]:.3f}) outside bounds {bounds_xy}", t0, 3)
        if not valid(p):
            return _fail("base_plan", f"{name} in collision", t0, 3)
    if interpolate_check(valid, start, goal, resolution_m, yaw_index=2):
        return _done(np.stack([start, goal]), "direct", t0, yaw_index=2)

    space = ob.SE2StateSpace()
    bounds = ob.RealVectorBounds(2)
    for i in range(2):
        bounds.setLow(i, float(lo[i]))
        bounds.setHigh(i, float(hi[i]))
    space.setBounds(bounds)
    space.setSubspaceWeight(1, 1.0)

    def to_state(s: ob.State, p: np.ndarray) -> None:
        s.setXY(float(p[0]), float(p[1]))
        s.setYaw(float(wrap_angle(p[2])))

    def from_state(s: ob.State) -> np.ndarray:
        return np.array([s.getX(), s.getY(), s.getYaw()])

    path = _ompl_solve(space, to_state, from_state, valid, start, goal, max_checks, rng_seed, resolution_m)
    if path is None:
        return _fail("base_plan", f"no path found within {max_checks} validity checks", t0, 3)
    return _done(path, "rrtconnect", t0, yaw_index=2)


def plan_joints(is_valid_q: Callable[[np.ndarray], bool], q_start: np.ndarray, q_goal: np.ndarray, lower: np.ndarray,
                upper: np.ndarray, max_checks: int = 20_000, rng_seed: int = 0, resolution_rad: float = 0.02,
                try_direct: bool = True) -> PlanResult:
    """Plan d joints (rad or m) from ``q_start`` to ``q_goal`` within [``lower``, ``upper``].

    ``is_valid_q(q)`` takes the (d,) planned joints. Segments are checked every ``resolution_rad``
    in the Euclidean joint norm (so no joint moves more than that between checks). An invalid or
    out-of-limits start or goal fails with "arm_other", a failed search with "arm_plan".
    ``try_direct=False`` skips the straight-segment shortcut (to exercise the planner).
    """
    t0 = time.perf_counter()
    start, goal = _vector(q_start, None, "q_start"), _vector(q_goal, None, "q_goal")
    d = start.size
    lower, upper = _vector(lower, d, "lower"), _vector(upper, d, "upper")
    if goal.size != d or np.any(lower > upper):
        raise ValueError(f"q_goal {goal.shape}, lower and upper must match q_start {start.shape} with lower <= upper")

    def valid(q: np.ndarray) -> bool:
        return bool(is_valid_q(q))

    for name, q in (("start", start), ("goal", goal)):
        out = np.flatnonzero((q < lower - LIMIT_TOL) | (q > upper + LIMIT_TOL))
        if out.size:
            i = int(out[0])
            return _fail("arm_other", f"{name} outside joint limits (joint {i}: {q[i]:.4f} not in "
                         f"[{lower[i]:.4f}, {upper[i]:.4f}])", t0, d)
        if not valid(q):
            return _fail("arm_other", f"{name} in collision", t0, d)
    if try_direct and interpolate_check(valid, start, goal, resolution_rad):
        return _done(np.stack([start, goal]), "direct", t0)

    space = ob.RealVectorStateSpace(d)
    bounds = ob.RealVectorBounds(d)
    for i in range(d):
        bounds.setLow(i, float(lower[i]))
        bounds.setHigh(i, float(max(upper[i], lower[i] + 1e-9)))
    space.setBounds(bounds)

    def to_state(s: ob.State, q: np.ndarray) -> None:
        for i, v in enumerate(np.clip(q, lower, upper).tolist()):
            s[i] = v

    def from_state(s: ob.State) -> np.ndarray:
        return np.array([s[i] for i in range(d)])

    path = _ompl_solve(space, to_state, from_state, valid, start, goal, max_checks, rng_seed, resolution_rad)
    if path is None:
        return _fail("arm_plan", f"no path found within {max_checks} validity checks", t0, d)
    return _done(path, "rrtconnect", t0)


def time_parametrize(path: np.ndarray, velocity_limits: np.ndarray, dt: float, speed_scale: float = 0.8,
                     yaw_index: int | None = None, max_step: float | None = 0.01, ramp_s: float = 0.3) -> np.ndarray:
    """Sample the piecewise-linear ``path`` (N, d) at the control period ``dt`` (s); returns (M, d).

    Row 0 is ``path[0]`` and the last row ``path[-1]`` (executors skip row 0). Each segment is run
    at the largest speed with every joint within its cap ``speed_scale * velocity_limits`` (rad/s
    or m/s), lowered to ``max_step / dt`` so that no step exceeds ``max_step`` (None: no cap). A
    path-speed factor in [0, 1] scales that; it changes by at most ``dt / ramp_s`` per step (full
    speed is reached in ``ramp_s``), starts and ends at 0, and at each interior waypoint is low
    enough that the jump of every joint's velocity there (the path turns: one segment's velocity
    hands over to the next's within a step) is at most ``cap * dt / ramp_s``: no joint accelerates
    faster than ``cap / ramp_s``, corners included (:func:`_speed_profile`). The motion slows at a
    bend but does not stop unless the bend reverses a joint at full speed; every waypoint lies
    within one step of a sample. With ``yaw_index`` that column is unwrapped (each difference taken
    the short way) and the output is continuous, not wrapped.
    """
    path = np.array(path, dtype=float)
    if path.ndim != 2 or path.shape[0] < 1:
        raise ValueError(f"path must be (N, d) with N >= 1, got shape {path.shape}")
    cap = speed_scale * _vector(velocity_limits, path.shape[1], "velocity_limits")
    if dt <= 0 or np.any(cap <= 0):
        raise ValueError("dt, speed_scale and every velocity limit must be positive")
    if max_step is not None:
        cap = np.minimum(cap, (1.0 - 1e-9) * max_step / dt)  # strictly below despite rounding
    path = unwrap_yaw(path, yaw_index)
    steps = np.diff(path, axis=0)
    path = path[np.concatenate([[True], np.any(np.abs(steps) > 1e-12, axis=1)])]
    if len(path) == 1:
        return path.copy()
    knots = np.concatenate([[0.0], np.cumsum(np.max(np.abs(np.diff(path, axis=0)) / cap, axis=1))])
    tau = _speed_profile(knots, np.diff(path, axis=0) / np.diff(knots)[:, None] / cap, ramp_s, dt)
    out = np.column_stack([np.interp(tau, knots, path[:, j]) for j in range(path.shape[1])])
    out[0], out[-1] = path[0], path[-1]
    return out


def ramp_duration_s(spec: RobotSpec, q_from: np.ndarray, q_to: np.ndarray, speed: float = 0.6) -> float:
    """Time (s) to move from ``q_from`` to ``q_to`` with every joint at most ``speed`` x its limit."""
    dq = np.abs(q_to - q_from)
    return float(np.max(dq / (speed * spec.velocity_limits()))) if dq.size else 0.0


def joint_ramp(spec: RobotSpec, q_from: np.ndarray, q_to: np.ndarray, dt: float, speed: float = 0.6,
               min_steps: int = 1) -> np.ndarray:
    """Joint vectors (T x n) from ``q_from`` (excluded) to ``q_to`` (included), smooth in time.

    A cosine (minimum-jerk-like) time profile; the peak speed stays under ``speed * pi / 2`` of
    each joint's limit, which is below the limit for ``speed <= 0.6``.
    """
    steps = max(min_steps, int(math.ceil(ramp_duration_s(spec, q_from, q_to, speed) / dt)))
    s = 0.5 - 0.5 * np.cos(np.linspace(0.0, math.pi, steps + 1)[1:])
    return q_from + s[:, None] * (q_to - q_from)


def base_validity(world: CollisionWorld, q_template: np.ndarray, base_indices: np.ndarray) -> Callable[[float, float, float], bool]:
    """``is_valid(x, y, yaw)``: the robot at ``q_template`` (full q, spec order) with the base joints
    ``base_indices`` (x, y, yaw order) set, free of collision in ``world`` (held bodies included).

    The world's "last query" configuration (used by ``detach`` without q) changes as it is called."""
    q = np.array(q_template, dtype=float)
    ix, iy, iyaw = (int(i) for i in base_indices)

    def is_valid(x: float, y: float, yaw: float) -> bool:
        q[ix], q[iy], q[iyaw] = x, y, yaw
        return not world.in_collision(q)

    return is_valid


def joint_validity(world: CollisionWorld, q_template: np.ndarray, indices: np.ndarray) -> Callable[[np.ndarray], bool]:
    """``is_valid(q_sub)``: the robot at ``q_template`` with joints ``indices`` set to ``q_sub``
    (same order), free of collision in ``world``; the other joints stay fixed."""
    q = np.array(q_template, dtype=float)
    idx = np.asarray(indices, dtype=int)

    def is_valid(q_sub: np.ndarray) -> bool:
        q[idx] = q_sub
        return not world.in_collision(q)

    return is_valid


def _ompl_solve(space: ob.StateSpace, to_state: Callable[[ob.State, np.ndarray], None],
                from_state: Callable[[ob.State], np.ndarray], valid: Callable[[np.ndarray], bool], start: np.ndarray,
                goal: np.ndarray, max_checks: int, seed: int, resolution: float) -> np.ndarray | None:
    """RRTConnect, then the rope shortcut, in a fresh seeded SimpleSetup; waypoints (N, d) or None.

    RRTConnect stops after ``max_checks`` state validity checks rather than after a time: a count
    ends at the same point of the same search on any machine and under any load, a clock does not."""
    _seed_ompl(seed)
    checks = [0]

    def counted(s: ob.State) -> bool:
        checks[0] += 1
        return valid(from_state(s))

    setup = og.SimpleSetup(space)
    setup.setStateValidityChecker(counted)
    si = setup.getSpaceInformation()
    si.setStateValidityCheckingResolution(resolution / space.getMaximumExtent())
    a, b = space.allocState(), space.allocState()
    to_state(a, start)
    to_state(b, goal)
    setup.setStartAndGoalStates(a, b)
    setup.setPlanner(og.RRTConnect(si))
    setup.solve(ob.PlannerTerminationCondition(lambda: checks[0] >= max_checks))
    if not setup.haveExactSolutionPath():
        return None
    solution = setup.getSolutionPath()
    setup.getPathSimplifier().ropeShortcutPath(solution)
    path = np.array([from_state(solution.getState(i)) for i in range(solution.getStateCount())])
    path[0], path[-1] = start, goal  # OMPL holds wrapped or clipped copies
    return path


def _seed_ompl(seed: int) -> None:
    """Reseed OMPL's seed generator (it needs a seed > 0), muting its re-seeding complaint."""
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(int(seed) % (2**31 - 1) + 1)
    ou.setLogLevel(level)


def _speed_profile(knots: np.ndarray, unit_velocity: np.ndarray, ramp_s: float, dt: float) -> np.ndarray:
    """Nominal (full-speed) time ``tau`` at each control sample of a path whose segment k spans
    ``knots[k]..knots[k+1]`` of it with joint velocities ``unit_velocity[k]`` (in caps) at full
    speed. From one step to the next no joint's velocity changes by more than ``A dt`` of its cap
    (``A = 1 / ramp_s``), at the corners too: the speed factor is at most ``sigma_k = A dt / max |unit_velocity[k]
    - unit_velocity[k-1]|`` at knot k (at most 1) (0 at both ends), each limit
    propagated backwards as the speed from which braking reaches it (``s^2 + 2 A dt s <= sigma^2 +
    2 A (tau_k - tau)``, taken at the end of the step), the samples integrated forwards, and a
    step whose velocity would change by more than ``A dt`` (the one that turns a corner, or the one
    after it) shortened until it does not. A library's time-optimal parametrisation (e.g. TOPP-RA)
    needs a smooth path; this one is a polyline that is followed exactly (every segment was
    collision-checked as a straight line), so its corners are slowed down to instead of rounded."""
    total = float(knots[-1])
    if ramp_s <= 0:
        return np.linspace(0.0, total, max(1, math.ceil(total / dt - 1e-9)) + 1)
    accel = 1.0 / ramp_s
    step_change = accel * dt  # the most a joint's velocity (in caps) may change from one step to the next
    floor = step_change / 3  # <= every sigma_k (jumps are at most 2): the motion always progresses
    offsets = np.concatenate([[np.zeros(unit_velocity.shape[1])],
                              np.cumsum(unit_velocity * np.diff(knots)[:, None], axis=0)])

    def at(t: float) -> np.ndarray:  # the path (in caps x s) at nominal time t
        k = min(int(np.searchsorted(knots, t, side="right")) - 1, len(unit_velocity) - 1)
        return offsets[k] + (t - knots[k]) * unit_velocity[k]

    jumps = np.max(np.abs(np.diff(unit_velocity, axis=0)), axis=1) if len(unit_velocity) > 1 else np.zeros(0)
    corner_tau = np.concatenate([knots[1:-1], [total]])
    corner_s = np.concatenate([np.minimum(1.0, step_change / np.maximum(jumps, 1e-12)), [0.0]])
    tau, speed, out = 0.0, 0.0, [0.0]
    here, velocity = at(0.0), np.zeros(unit_velocity.shape[1])
    while total - tau > 1e-12:
        ahead = corner_tau > tau
        reach = corner_s[ahead] ** 2 + 2.0 * accel * (corner_tau[ahead] - tau)
        limit = float((np.sqrt(step_change ** 2 + reach) - step_change).min())
        new = max(min(speed + step_change, 1.0, limit), floor)
        for _ in range(12):  # shorten a step that changes a joint's velocity too much (bisection on its speed)
            nxt = at(min(tau + new * dt, total))
            if new <= floor or np.max(np.abs((nxt - here) / dt - velocity)) <= step_change * (1 + 1e-6):
                break
            new = max(floor, new * 0.7)
        tau = min(tau + new * dt, total)
        there = at(tau)
        velocity, here, speed = (there - here) / dt, there, new
        out.append(tau)
    return np.asarray(out)


def unwrap_yaw(path: np.ndarray, yaw_index: int | None) -> np.ndarray:
    """``path`` with column ``yaw_index`` made continuous from its first value (differences wrapped)."""
    if yaw_index is None or len(path) < 2:
        return path
    path = path.copy()
    path[1:, yaw_index] = path[0, yaw_index] + np.cumsum(wrap_angle(np.diff(path[:, yaw_index])))
    return path


def _vector(v: Sequence[float] | np.ndarray, size: int | None, name: str) -> np.ndarray:
    a = np.array(v, dtype=float)
    if a.ndim != 1 or (size is not None and a.size != size) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite vector of length {size or 'd'}, got {np.shape(v)}")
    return a


def _fail(failure: str, reason: str, t0: float, d: int) -> PlanResult:
    return PlanResult(False, np.zeros((0, d)), reason, time.perf_counter() - t0, failure)


def _done(path: np.ndarray, reason: str, t0: float, yaw_index: int | None = None) -> PlanResult:
    return PlanResult(True, unwrap_yaw(path, yaw_index), reason, time.perf_counter() - t0, None)
