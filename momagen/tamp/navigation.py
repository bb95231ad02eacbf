"""Where the base goes and how it drives there, for one attempt.

:class:`Navigator` proposes stances (the source's stance moved with the object first, then sampled
base poses ranked by footprint, reach and ray-cast visibility) and the arrival configurations at a
stance (the eyes on the target: hard visibility while manipulating), and executes the drive: the
pose it drives in (the source's carry pose when the method retracts: soft retraction), the OMPL
base path, the visibility-costed route that replaces it where the target would be hidden (soft
visibility, :mod:`~.routes`), the gaze of the torso along the way and the timing of every row
within the velocity limits. Base-replay methods send the source's base and torso instead.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterator, Sequence

import numpy as np

from momagen.planning import motion
from momagen.planning.kinematics import Kinematics
from momagen.tamp import gaze, routes, samplers, visibility
from momagen.tamp.command import Commander
from momagen.tamp.methods import Method
from momagen.tamp.search_log import SearchLog
from momagen.tamp.source import SourceMotion, effective_reference, reference_pose
from momagen.taskspec.task import ROBOT_FRAME
from momagen.world.geometry import T_from_xyyaw, T_inv, wrap_angle

log = logging.getLogger(__name__)

Bounds = tuple[tuple[float, float], tuple[float, float]]


class Navigator:
    """Stances, arrival poses and drives of one attempt, moving the robot through ``cmd``."""

    def __init__(self, cmd: Commander, kin: Kinematics, method: Method, source: SourceMotion,
                 log: SearchLog | None = None) -> None:
        self.cmd, self.kin, self.method, self.source = cmd, kin, method, source
        self.spec, self.backend, self.scene, self.config = cmd.spec, cmd.backend, cmd.scene, cmd.config
        self.tree, self.rng = cmd.tree, cmd.rng
        self.base_idx, self.torso_idx = cmd.base_idx, cmd.torso_idx
        self.log = log
        self.grids: dict[tuple, routes.SightGrid] = {}

    # ------------------------------------------------------------------ where to stand
    def look_point(self, obj: str | None, targets: dict[str, np.ndarray]) -> np.ndarray:
        """The point the eyes aim at: just above ``obj``, else the mean of the arms' first targets."""
        if obj is not None:
            return self.backend.object_pose(obj)[:3, 3] + np.array([0.0, 0.0, 0.03])
        return np.mean([t[0][:3, 3] for t in targets.values()], axis=0)

    def visible_fraction(self, q: np.ndarray, obj: str | None) -> float:
        """Hard visibility at ``q``: fraction of the target's sample points seen by the eyes (ray cast)."""
        if obj is None:
            return 1.0
        cam = self.spec.cameras[self.spec.head_camera]
        points_body = visibility.object_surface_points(self.scene.body(obj), self.config.visibility_points,
                                                       np.random.default_rng(0))
        T_obj = self.backend.object_pose(obj)
        points = points_body @ T_obj[:3, :3].T + T_obj[:3, 3]
        with self.backend.looking() as world:
            world.set_robot_q(q)
            return float(visibility.visible_fraction(world, cam, world.link_pose(cam.frame), points, world.object_id(obj)))

    def stances(self, i: int, flat_targets: Sequence[tuple[str, np.ndarray]], look_point: np.ndarray,
                look_object: str) -> list[samplers.BaseCandidate]:
        """Ranked base candidates for phase ``i``: the source's stance moved with the object (and a few
        perturbations of it), then up to ``base_ik_top_k`` sampled ones (rejections counted on the tree)."""
        cfg = self.config
        with self.tree.timed("base_sampling"):
            stream = samplers.base_pose_candidates(self.spec, self.kin, self.cmd.world, flat_targets, look_point,
                                                   self.rng, n=cfg.base_candidates, q_current=self.cmd.q_cmd,
                                                   backend=self.backend, object_name=look_object,
                                                   n_points=cfg.visibility_points)
            candidates = []
            for c in stream:
                if isinstance(c, samplers.Rejection):
                    self.tree.rejections[c.stage] += 1
                    continue
                candidates.append(c)
                if len(candidates) >= cfg.base_ik_top_k:
                    break
        return self.source_relative_bases(i) + candidates

    def source_relative_bases(self, i: int) -> list[samplers.BaseCandidate]:
        """Where the source stood relative to the phase's object, moved with the object (and a few
        perturbations of it): the operator's choice is usually a good one, so it is tried first."""
        seg = next(iter(self.source.phases[i].acting), None)
        if seg is None or seg.object_ref == ROBOT_FRAME:
            return []
        T_ref_new = effective_reference(seg, reference_pose(self.backend, seg))
        x, y, yaw = self.source.pregrasp_q(i)[self.base_idx]
        T_base_src = T_from_xyyaw(x, y, yaw)
        T_base_new = T_ref_new @ T_inv(seg.T_world_ref_src) @ T_base_src
        x0, y0, yaw0 = T_base_new[0, 3], T_base_new[1, 3], math.atan2(T_base_new[1, 0], T_base_new[0, 0])
        out = []
        for k in range(4):
            dx, dy, dyaw = (0.0, 0.0, 0.0) if k == 0 else (*self.rng.normal(0.0, 0.05, 2), self.rng.normal(0.0, 0.1))
            if not self.cmd.world.base_footprint_in_collision(x0 + dx, y0 + dy, yaw0 + dyaw):
                out.append(samplers.BaseCandidate(x0 + dx, y0 + dy, yaw0 + dyaw, float("inf"), float("nan"), float("nan")))
        return out

    def arrival_candidates(self, i: int, q_pre: np.ndarray, look_point: np.ndarray) -> Iterator[np.ndarray]:
        """Arrival configurations: base and torso of ``q_pre`` with the arms as they will arrive (in
        the source's carry pose when the method retracts before driving, else as they are now),
        then the same with torsos from look-at solves that aim the eyes at ``look_point``. Only
        collision-free ones are yielded (the drive ends in them)."""
        q_arrive = self.cmd.q_cmd.copy()
        carry = self.source.carry_pose(i) if self.method.has("retraction") else None
        if carry is not None:
            for side in self.spec.arms:
                idx = self.spec.group_indices(f"{side}_arm")
                q_arrive[idx] = carry[idx]
        q_arrive[self.base_idx] = q_pre[self.base_idx]
        q_arrive[self.torso_idx] = q_pre[self.torso_idx]
        world = self.cmd.world
        if not world.in_collision(q_arrive):
            yield q_arrive
        with self.tree.timed("arm_ik"):
            looks = [q for q in samplers.torso_candidates(self.kin, q_arrive, look_point, self.rng,
                                                         self.config.torso_candidates)
                     if not isinstance(q, samplers.Rejection)]
        yield from (q for q in looks if not world.in_collision(q))

    def carry_q(self, i: int) -> np.ndarray | None:
        """The commanded configuration with torso and arms in phase ``i``'s carry pose (the base
        where it is now); None if the source did not drive in that phase."""
        carry = self.source.carry_pose(i)
        if carry is None:
            return None
        q = self.cmd.q_cmd.copy()
        q[self.cmd.commanded] = carry[self.cmd.commanded]
        q[self.base_idx] = self.cmd.q_cmd[self.base_idx]
        return q

    def room_bounds(self) -> Bounds:
        floors = [b for b in self.scene.bodies if b.kind == "floor"]
        if not floors:
            return ((-10.0, 10.0), (-10.0, 10.0))
        f = floors[0]
        hx, hy = f.params["size"][0] / 2, f.params["size"][1] / 2
        x, y = f.T_world_body[0, 3], f.T_world_body[1, 3]
        return ((x - hx, x + hx), (y - hy, y + hy))

    # ------------------------------------------------------------------ the drive
    def drive(self, i: int, goal_xyyaw: tuple[float, float, float], q_arrive: np.ndarray, node: int,
              replay: np.ndarray | None = None) -> bool:
        """Drive to ``goal_xyyaw`` and settle the torso on ``q_arrive``'s (or send ``replay``, the
        source's base and torso rows, open loop). False, with the failure on the tree, when no base
        path is found."""
        cfg, cmd = self.config, self.cmd
        if replay is not None:
            self.replay_drive(i, replay)
            return True
        look_object = self.source.phases[i].look_object
        in_sight = self.method.has("visibility_navigating") and look_object is not None
        point = self.look_point(look_object, {}) if in_sight else None
        node = self.tree.add(node, "base_plan", {"goal": list(goal_xyyaw)}, q=q_arrive)
        is_valid = self.to_driving_pose(i, goal_xyyaw, q_arrive, node)
        start = tuple(float(v) for v in cmd.q_cmd[self.base_idx])
        with self.tree.timed("base_planning"):
            result = motion.plan_base(is_valid, start, goal_xyyaw, self.room_bounds(), cfg.base_plan_checks,
                                      int(self.rng.integers(1 << 31)))
        if not result.success:
            self.tree.set_outcome(node, "fail", result.reason)
            self.tree.fail("base_plan", i, result.reason, len(cmd.steps))
            return False
        base_path = result.path
        if in_sight:  # keep the target in sight where that is cheaper
            with self.tree.timed("base_planning"):
                base_path = self.sighted_path(i, node, base_path, point, look_object, is_valid)
        if self.log is not None:
            self.log.base_path(i, base_path)
        if in_sight:  # face the target while driving where that stays collision free
            with self.tree.timed("base_planning"):
                base_path = gaze.face_target_path(base_path, point[:2], is_valid)
        qs = self.gaze_drive(i, base_path, q_arrive, point) if in_sight else self.timed_drive(base_path)
        start_step = len(cmd.steps)
        cmd.send_q(qs)
        cmd.nav_steps.append((start_step, len(cmd.steps), look_object or ""))
        # Settle the torso on the candidate's eyes pose.
        q_settled = cmd.q_cmd.copy()
        q_settled[self.torso_idx] = q_arrive[self.torso_idx]
        cmd.send_q(motion.time_parametrize(np.stack([cmd.q_cmd, q_settled]), self.spec.velocity_limits(),
                                           self.backend.control_dt, cfg.arm_speed)[1:])
        self.tree.set_outcome(node, "ok", f"drove {len(qs)} steps")
        return True

    def replay_drive(self, i: int, replay: np.ndarray) -> None:
        """Send the replayed base and torso rows open loop (after a short ramp onto the first one);
        the steps in which the base moves count as navigation."""
        cmd = self.cmd
        rows = replay.copy()
        rows[:, self.base_idx[2]] += cmd.same_heading_turns(rows[0])[self.base_idx[2]] - rows[0, self.base_idx[2]]
        ramp = motion.time_parametrize(np.stack([cmd.q_cmd, rows[0]]), self.spec.velocity_limits(),
                                       self.backend.control_dt, self.config.arm_speed)[1:]
        cmd.send_q(ramp)
        start = len(cmd.steps)
        cmd.send_q(rows[1:])
        base = replay[:, self.base_idx]
        moved = np.flatnonzero(np.abs(np.diff(base, axis=0)).max(axis=1) > 1e-3)
        if moved.size:
            cmd.nav_steps.append((start + int(moved[0]), start + int(moved[-1]) + 1,
                                  self.source.phases[i].look_object or ""))

    def to_driving_pose(self, i: int, goal_xyyaw: tuple[float, float, float], q_arrive: np.ndarray,
                        node: int) -> Callable[[float, float, float], bool]:
        """Move the torso and arms, in one collision-checked joint path, to the pose the robot drives
        to ``goal_xyyaw`` in, and return the base validity in that pose.

        The pose is the source's carry pose of phase ``i`` (how the operator carried what it held)
        when the method retracts, else the current one. Where it collides at the goal (a crouched
        torso lowers an arm onto the counter, a turned one swings the held plate into the shelf's)
        but does not with the arrival torso (``q_arrive``'s), it takes the arrival torso: the compact
        pose is a soft constraint and reaching the base a hard one; a ``drive_pose`` node records it.
        When there is no joint path to the carry pose, the current pose (with the same rule) is
        next; with none, the robot drives as it is and the base planner reports the goal in collision."""
        cmd = self.cmd
        carry = self.carry_q(i) if self.method.has("retraction") else None
        for q in ([] if carry is None else [carry]) + [cmd.q_cmd.copy()]:
            is_valid = motion.base_validity(cmd.world, q, self.base_idx)
            arrival = not is_valid(*goal_xyyaw)
            if arrival:  # q is a copy already (carry_q and q_cmd.copy())
                q[self.torso_idx] = q_arrive[self.torso_idx]
                is_valid = motion.base_validity(cmd.world, q, self.base_idx)
                if not is_valid(*goal_xyyaw):
                    continue
            moving = cmd.moving_joints(q)
            result = cmd.follow_joint_path(q, moving) if moving.size else None
            ok = result is None or result.success
            if arrival:
                self.tree.add(node, "drive_pose", {"torso": [float(v) for v in q[self.torso_idx]]}, "ok" if ok else "fail",
                              "the driving pose collides at the goal; the torso takes its arrival pose before driving"
                              if ok else f"no path to the arrival torso here: {result.reason}")
            if ok:
                return is_valid
            log.info("phase %d: no path to the driving pose (%s)", i, result.reason)
        return motion.base_validity(cmd.world, cmd.q_cmd, self.base_idx)

    def gaze_drive(self, i: int, base_path: np.ndarray, q_arrive: np.ndarray, point: np.ndarray) -> np.ndarray:
        """Soft visibility for the drive along ``base_path``: first turn the torso (at the start base, on a
        collision-checked path) to aim the eyes at ``point``, or towards the side it will come round
        from when it is behind (:func:`~.gaze.aim_torso`), then time the drive with the torso
        blending from there to ``q_arrive``'s torso (:meth:`timed_drive`) and re-aim it along the way
        (:func:`~.gaze.gaze_torso_path`). Where that collides, the torso keeps the blend
        (:func:`~.gaze.clear_gaze_path`); where the aim or the blend collides, the robot drives in
        its driving pose, as the base path was checked."""
        cmd = self.cmd
        rows = np.repeat(cmd.q_cmd[None], len(base_path), axis=0)
        rows[:, self.base_idx] = base_path
        with self.tree.timed("base_planning"):
            bearing = float(gaze.bearings_along(rows, self.base_idx, point[:2])[0])
            q_aim = cmd.q_cmd.copy()
            q_aim[self.torso_idx] = gaze.aim_torso(self.kin, cmd.q_cmd, point, bearing, self.rng)
        # The base path was checked with the torso of the driving pose; the aim and the torso's
        # blend to the arrival torso along the drive swing the arms, so they are checked too. Where
        # they collide, the robot drives as checked (the torso settles at the goal, see drive).
        collides = cmd.world.in_collision
        with self.tree.timed("base_planning"):
            blocked = collides(q_aim) or any(collides(q) for q in self.timed_drive(base_path, q_arrive[self.torso_idx],
                                                                                  q_aim))
        if blocked:
            log.info("phase %d: the aimed torso collides along the drive; driving in the driving pose", i)
            return self.timed_drive(base_path)
        moving = cmd.moving_joints(q_aim)
        if moving.size and not cmd.follow_joint_path(q_aim, moving).success:
            log.info("phase %d: no path to aim the eyes before driving", i)
            return self.timed_drive(base_path)
        qs = self.timed_drive(base_path, q_arrive[self.torso_idx])
        with self.tree.timed("base_planning"):
            return gaze.gaze_torso_path(self.kin, qs, point, self.rng, self.backend.control_dt,
                                              collides=cmd.world.in_collision)

    def timed_drive(self, base_path: np.ndarray, torso_end: np.ndarray | None = None,
                    q_start: np.ndarray | None = None) -> np.ndarray:
        """(T, n) commanded rows of the drive along ``base_path`` (the base at ``drive_speed`` of its
        limits, everything else as in ``q_start``, default: as commanded now). With ``torso_end`` the
        torso blends linearly from there to it along the path at no more than ``arm_speed`` of its
        limits, and a short drive is slowed so that the torso arrives in time: row to row, no joint
        outruns its motor."""
        cfg, vel = self.config, self.spec.velocity_limits()
        q_cmd = self.cmd.q_cmd if q_start is None else q_start
        cols, caps = [base_path], [cfg.drive_speed * vel[self.base_idx]]
        if torso_end is not None:
            progress = np.concatenate([[0.0], np.cumsum(np.max(np.abs(np.diff(base_path, axis=0)) / caps[0], axis=1))])
            s = progress / progress[-1] if progress[-1] > 0 else np.linspace(0.0, 1.0, len(base_path))
            cols.append((1 - s)[:, None] * q_cmd[self.torso_idx] + s[:, None] * np.asarray(torso_end, float))
            caps.append(cfg.arm_speed * vel[self.torso_idx])
        timed = motion.time_parametrize(np.column_stack(cols), np.concatenate(caps), self.backend.control_dt, 1.0,
                                        yaw_index=2, max_step=None)[1:]
        qs = np.repeat(q_cmd[None], len(timed), axis=0)
        qs[:, self.base_idx] = timed[:, :3]
        if torso_end is not None:
            qs[:, self.torso_idx] = timed[:, 3:]
        return qs

    # ------------------------------------------------------------------ soft visibility of the route
    def sighted_path(self, i: int, node: int, path: np.ndarray, point: np.ndarray, obj: str,
                     is_valid: Callable[[float, float, float], bool]) -> np.ndarray:
        """Soft visibility of the base path (:mod:`~.routes`): when the target is hidden from more
        than one cell of the planned ``path``, the cheapest route on the sight grid (headings towards
        the target, segments the grid's cells do not clear re-planned) replaces the path if it costs
        less. A ``base_route`` search node records both."""
        cfg = self.config
        grid = self.sight_grid(i, obj, point)
        if np.count_nonzero(~grid.seen_at(routes.densify(path[:, :2], cfg.route_cell_m))) <= 1:
            return path
        yaw_offset = wrap_angle(float(path[-1, 2]) - math.atan2(point[1] - path[-1, 1], point[0] - path[-1, 0]))

        def valid(p: np.ndarray) -> bool:
            return bool(is_valid(float(p[0]), float(p[1]), float(p[2])))

        w = cfg.route_hidden_weight
        before = routes.hidden_length(path[:, :2], grid)
        values = {"length_m": round(before[0], 2), "hidden_m": round(before[1], 2)}
        route = routes.grid_route(grid, path[0, :2], path[-1, :2], w)
        if route is None:
            self.tree.add(node, "base_route", values, "kept", "start and goal not connected on the sight grid")
            return path
        facing = lambda xy: _facing(xy, point, yaw_offset)  # noqa: E731
        route = routes.shortcut(route, grid, w, lambda a, b: motion.interpolate_check(
            valid, facing(a)[0], facing(b)[0], 2 * motion.BASE_RESOLUTION_M, yaw_index=2))
        waypoints = facing(route)
        waypoints[0], waypoints[-1] = path[0], path[-1]
        # The grid's cells were cleared heading straight at the target, the route's waypoints head at
        # it plus the goal's offset: a waypoint where the driving robot then collides is dropped.
        waypoints = waypoints[[0, *(k for k in range(1, len(waypoints) - 1) if valid(waypoints[k])), len(waypoints) - 1]]
        pieces = [waypoints[:1]]
        for k in range(1, len(waypoints)):  # straight segments; where one collides, OMPL from there to the goal
            a, b = waypoints[k - 1], waypoints[k]
            if motion.interpolate_check(valid, a, b, motion.BASE_RESOLUTION_M, yaw_index=2):
                pieces.append(b[None])
                continue
            piece = motion.plan_base(is_valid, a, path[-1], self.room_bounds(), cfg.base_plan_checks // 2,
                                     int(self.rng.integers(1 << 31)))
            if not piece.success:
                self.tree.add(node, "base_route", values, "kept", f"no path from the route to the goal: {piece.reason}")
                return path
            pieces.append(piece.path[1:])
            break
        new = motion.unwrap_yaw(np.concatenate(pieces), 2)
        after = routes.hidden_length(new[:, :2], grid)
        values.update(route_length_m=round(after[0], 2), route_hidden_m=round(after[1], 2))
        if after[0] + w * after[1] >= before[0] + w * before[1]:
            self.tree.add(node, "base_route", values, "kept", "the planned path costs no more")
            return path
        self.tree.add(node, "base_route", values, "ok")
        return new

    def sight_grid(self, i: int, obj: str, point: np.ndarray) -> routes.SightGrid:
        """The room's sight grid of ``obj`` for phase ``i``'s drive from the robot as it is now, in
        its driving pose (cached per configuration and object; cells are evaluated as they are
        needed): a cell is free where the robot in that pose clears the scene facing ``point``."""
        key = (i, obj, *np.round(self.cmd.q_cmd, 3))
        if key not in self.grids:
            q_drive = self.cmd.q_cmd.copy()
            is_valid = motion.base_validity(self.cmd.world, q_drive, self.base_idx)
            free = lambda xy: np.array([is_valid(*p) for p in _facing(xy, point)], bool)  # noqa: E731
            self.grids[key] = routes.SightGrid(self.room_bounds(), self.config.route_cell_m, free,
                                                self.sightline_fn(q_drive, obj, point))
        return self.grids[key]

    def sightline_fn(self, q_drive: np.ndarray, obj: str, point: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """``seen(xy)``: whether ``obj`` is in sight from the eyes (at their height in ``q_drive``,
        moved towards the target by their offset ahead of the base) with the base at each of the
        (N, 2) floor points, the robot and what it holds being out of the way."""
        cam = self.spec.cameras[self.spec.head_camera]
        backend = self.backend
        with backend.looking() as world:
            world.set_robot_q(q_drive)
            eye = world.link_pose(cam.frame)[:3, 3]
        base_xy, yaw = q_drive[self.base_idx[:2]], float(q_drive[self.base_idx[2]])
        ahead = float(np.dot(eye[:2] - base_xy, [math.cos(yaw), math.sin(yaw)]))
        points_body = visibility.object_surface_points(self.scene.body(obj), self.config.visibility_points // 3,
                                                       np.random.default_rng(0))
        points = visibility.transform_points(backend.object_pose(obj), points_body)
        away = np.array([b[1] for b in self.room_bounds()]) + 100.0
        held = [o for o in (backend.held_object(s) for s in self.spec.arms) if o is not None]

        def seen(xy: np.ndarray) -> np.ndarray:
            xy = np.asarray(xy, float).reshape(-1, 2)
            toward = point[:2] - xy
            toward /= np.maximum(np.linalg.norm(toward, axis=1, keepdims=True), 1e-9)
            eyes = np.column_stack([xy + ahead * toward, np.full(len(xy), eye[2])])
            with backend.looking() as world:
                q = q_drive.copy()
                q[self.base_idx[:2]] = away
                world.set_robot_q(q)
                for k, o in enumerate(held):
                    world.set_object_pose(o, T_from_xyyaw(away[0] + k + 1, away[1], 0.0))
                return visibility.sightlines(world, eyes, points, world.object_id(obj), cam.near)
        return seen


def _facing(xy: np.ndarray, point: np.ndarray, yaw_offset: float = 0.0) -> np.ndarray:
    """(N, 3) base poses at the floor points ``xy`` heading towards ``point`` (plus ``yaw_offset``)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    return np.column_stack([xy, np.arctan2(point[1] - xy[:, 1], point[0] - xy[:, 0]) + yaw_offset])
