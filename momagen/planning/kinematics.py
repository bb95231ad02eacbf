"""Forward kinematics, frame Jacobians and inverse kinematics of a :class:`RobotSpec` robot.

Built on pinocchio. Joint vectors ``q`` are always in ``spec.joint_names`` order (base x, y in m
and yaw in rad first); the mapping to pinocchio's own order is made by name at load. Poses are
4x4 transforms ``T_world_frame`` (see :mod:`momagen.world.geometry`).

IK never moves the base: the base pose is an input carried by ``q_seed``. An :class:`IKProblem`
names the joints that may move and the tasks (frame poses, a head-camera look-at point). The
solver builds (once, cached) a reduced pinocchio model that keeps only those joints, so that an
iteration costs a few microseconds of FK, and expresses every target in that model's frame. It
then runs Levenberg-Marquardt on the stacked task error ``e`` (local-frame ``log6`` for poses)::

    dq = J^T (J J^T + lambda I)^-1 e,   lambda = e^T e / 2 + lambda_min

with the step capped, joints clipped to their limits and joints pinned at a limit (that the step
would push further) frozen. The seed is tried first, then random restarts drawn uniformly inside
the limits from the caller's generator.

A :class:`Kinematics` holds pinocchio ``Data`` buffers: use one instance per thread.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import eigenpy
import numpy as np
import pinocchio as pin

from momagen.errors import UnknownNameError
from momagen.world.robot import ArmSpec, RobotSpec


@dataclass(frozen=True)
class IKResult:
    """Outcome of an IK solve. ``q`` is the full joint vector (spec order), within joint limits.

    ``pos_err_m`` / ``rot_err_rad`` are the worst residuals over the tasks; for a look-at the
    rotation residual is the angle between the camera +x axis and the direction to the point.
    ``iterations`` counts LM iterations over all attempts, ``restarts`` the random restarts used.
    """

    success: bool
    q: np.ndarray
    pos_err_m: float
    rot_err_rad: float
    iterations: int
    restarts: int
    reason: str


@dataclass(frozen=True)
class IKOptions:
    """Solver settings; success means within both tolerances (1 mm and 1 degree by default)."""

    pos_tol_m: float = 1e-3
    rot_tol_rad: float = math.radians(1.0)
    max_iters: int = 60  # LM iterations per attempt
    max_restarts: int = 30  # random restarts after the seed attempt
    rot_weight_m: float = 0.3  # metres of position error worth one radian of rotation error
    roll_weight: float = 0.2  # weight of the look-at camera roll penalty (pointing has weight 1)
    max_step_rad: float = 0.5  # largest change of one joint per iteration (rad or m)
    lambda_min: float = 1e-5  # damping floor
    stall_iters: int = 8  # an attempt ends after this many iterations without 1 % progress


@dataclass(frozen=True)
class IKProblem:
    """What to solve: the joints that move and the tasks; every other joint keeps ``q_seed``.

    ``poses`` are (frame name, 4x4 ``T_world_target``) pairs; ``look_at_world`` is a world point
    (m) the head camera's +x axis must pass through, its roll (y axis off horizontal) penalised.
    """

    joints: tuple[str, ...]
    q_seed: np.ndarray
    poses: tuple[tuple[str, np.ndarray], ...] = ()
    look_at_world: np.ndarray | None = None
    options: IKOptions = field(default_factory=IKOptions)


class _Best(NamedTuple):
    score: float  # max(pos_err / pos_tol, rot_err / rot_tol); <= 1 is success
    q: np.ndarray  # the chain's joints
    pos_err_m: float
    rot_err_rad: float


_NONE = _Best(math.inf, np.zeros(0), math.inf, math.inf)


@dataclass(frozen=True)
class _Anchor:
    """How a frame hangs off a chain: the locked joint above it, and the chain's reach."""

    frame_id: int  # in the reduced model
    root_joint: int  # full-model joint whose placement links the world and the reduced model
    T_red_root: pin.SE3  # that joint's placement in the reduced model (constant)
    p_red_first: np.ndarray  # origin (m) of the first moving joint, in the reduced model
    first_joint: str
    reach_m: float  # bound on |frame origin - first joint origin|: the sum of link lengths


class _Chain:
    """A reduced pinocchio model that keeps only ``joints``; every other joint is locked at 0."""

    def __init__(self, full: pin.Model, spec: RobotSpec, joints: tuple[str, ...]) -> None:
        self.full = full
        self.keep = {full.getJointId(j) for j in joints}
        self.model = pin.buildReducedModel(full, [j for j in range(1, full.njoints) if j not in self.keep],
                                           pin.neutral(full))
        self.data = self.model.createData()
        self.names = tuple(self.model.names[j] for j in range(1, self.model.njoints))
        self.q_index = np.array([spec.joint_names.index(n) for n in self.names], dtype=int)
        self.lower, self.upper = spec.limits(self.names)
        pin.framesForwardKinematics(self.model, self.data, pin.neutral(self.model))
        self._anchors: dict[str, _Anchor] = {}

    def anchor(self, frame: str) -> _Anchor:
        if frame in self._anchors:
            return self._anchors[frame]
        full, fid = self.full, self.full.getFrameId(frame)
        path, root = [], full.frames[fid].parentJoint
        while root != 0 and root in self.keep:
            path.append(root)
            root = full.parents[root]
        above = root
        while above != 0:
            if above in self.keep:
                raise ValueError(f"frame '{frame}' hangs below the locked joint '{full.names[root]}', "
                                 f"itself below the solved joint '{full.names[above]}'")
            above = full.parents[above]
        if not path:
            raise ValueError(f"frame '{frame}' is not moved by any of the joints {', '.join(self.names)}")
        T_red_root = self.data.oMf[self.model.getFrameId(full.names[root])].copy()
        reach = sum(float(np.linalg.norm(full.jointPlacements[k].translation)) for k in path[:-1])
        reach += float(np.linalg.norm(full.frames[fid].placement.translation))
        p_red_first = T_red_root.act(full.jointPlacements[path[-1]].translation)
        anchor = _Anchor(self.model.getFrameId(frame), root, T_red_root, p_red_first, full.names[path[-1]], reach)
        self._anchors[frame] = anchor
        return anchor


class Kinematics:
    """FK, Jacobians and IK of one robot, which it reads only through its spec."""

    def __init__(self, spec: RobotSpec) -> None:
        self.spec = spec
        model = pin.buildModelFromUrdf(str(spec.urdf_path))
        extra = [j for j in range(1, model.njoints) if model.names[j] not in spec.joints]
        self.model = pin.buildReducedModel(model, extra, pin.neutral(model)) if extra else model
        self.data = self.model.createData()
        self._n = len(spec.joint_names)
        ids = [self.model.getJointId(n) for n in spec.joint_names]
        if self.model.nq != self._n or any(self.model.joints[i].nq != 1 for i in ids):
            raise ValueError(f"{spec.urdf_path}: every controlled joint must have exactly one DoF")
        self._pin_index = np.array([self.model.joints[i].idx_q for i in ids], dtype=int)
        self._identity = bool(np.all(self._pin_index == np.arange(self._n)))
        self._frames = {f.name: i for i, f in reversed(list(enumerate(self.model.frames)))}
        self._chains: dict[tuple[str, ...], _Chain] = {}
        self._reach_m = {s: self._chain(a.joints).anchor(a.eef_frame).reach_m for s, a in spec.arms.items()}
        torso_q = spec.keyframe_q("untucked")[spec.group_indices("torso")]
        self._p_base_shoulder = {side: self._shoulder_in_base(side, torso_q) for side in spec.arms}

    @property
    def arm_reach_m(self) -> dict[str, float]:
        """Max reach (m) of each arm: the summed link lengths from shoulder to eef frame origin."""
        return dict(self._reach_m)

    # ------------------------------------------------------------------ forward kinematics
    def frame_id(self, frame: str) -> int:
        """Pinocchio frame index of a URDF link (or joint) name."""
        if frame not in self._frames:
            raise UnknownNameError("frame", frame, self.spec.links)
        return self._frames[frame]

    def fk(self, q: np.ndarray, frame: str) -> np.ndarray:
        """4x4 ``T_world_frame`` of a URDF link or frame at configuration ``q``."""
        fid = self.frame_id(frame)
        pin.forwardKinematics(self.model, self.data, self._to_pin(q))
        return pin.updateFramePlacement(self.model, self.data, fid).homogeneous

    def fk_many(self, q: np.ndarray, frames: tuple[str, ...] | list[str]) -> dict[str, np.ndarray]:
        """``{frame: T_world_frame}`` for several frames, with one FK pass."""
        ids = [self.frame_id(f) for f in frames]
        pin.forwardKinematics(self.model, self.data, self._to_pin(q))
        return {f: pin.updateFramePlacement(self.model, self.data, i).homogeneous for f, i in zip(frames, ids)}

    def jacobian(self, q: np.ndarray, frame: str, joints: tuple[str, ...] | list[str]) -> np.ndarray:
        """6xN world-aligned Jacobian of ``frame``'s origin: rows (v in m/s, w in rad/s) per unit joint rate."""
        fid = self.frame_id(frame)
        cols = [self.model.joints[self.model.getJointId(j)].idx_v for j in self._check_joints(joints)]
        return pin.computeFrameJacobian(self.model, self.data, self._to_pin(q), fid, pin.LOCAL_WORLD_ALIGNED)[:, cols]

    # ------------------------------------------------------------------ reach
    def reach_margin(self, side: str, T_world_base: np.ndarray, point_world: np.ndarray,
                     torso_q: np.ndarray | None = None) -> float:
        """Arm reach minus the distance (m) from the shoulder to ``point_world``; < 0 is out of reach.

        The shoulder is the origin of the arm's first joint with the base at ``T_world_base`` and
        the torso at ``torso_q`` (default: the 'untucked' keyframe). A cheap filter before IK.
        """
        self._arm(side)
        p_base = self._p_base_shoulder[side] if torso_q is None else self._shoulder_in_base(side, torso_q)
        p_world_shoulder = T_world_base[:3, :3] @ p_base + T_world_base[:3, 3]
        return self._reach_m[side] - float(np.linalg.norm(np.asarray(point_world) - p_world_shoulder))

    def reach_check(self, side: str, T_world_base: np.ndarray, point_world: np.ndarray,
                    torso_q: np.ndarray | None = None) -> bool:
        """True if ``point_world`` may be within the arm's reach (see :meth:`reach_margin`)."""
        return self.reach_margin(side, T_world_base, point_world, torso_q) >= 0.0

    def _shoulder_in_base(self, side: str, torso_q: np.ndarray) -> np.ndarray:
        arm = self._arm(side)
        q = self.spec.keyframe_q("untucked")
        q[self.spec.group_indices("torso")] = torso_q
        a = self._chain(arm.joints).anchor(arm.eef_frame)
        pin.forwardKinematics(self.model, self.data, self._to_pin(q))
        T_world_base = pin.updateFramePlacement(self.model, self.data, self.frame_id(self.spec.base_link))
        p_joint = self.model.jointPlacements[self.model.getJointId(a.first_joint)].translation
        return T_world_base.actInv(self.data.oMi[a.root_joint].act(p_joint))

    # ------------------------------------------------------------------ IK entry points
    def solve_arm(self, side: str, T_world_target: np.ndarray, q_seed: np.ndarray, rng: np.random.Generator,
                  options: IKOptions | None = None) -> IKResult:
        """Put the arm's eef frame at ``T_world_target``, moving only that arm's joints."""
        arm = self._arm(side)
        return self.solve(IKProblem(arm.joints, q_seed, ((arm.eef_frame, T_world_target),),
                                    options=options or IKOptions()), rng)

    def solve_arm_torso(self, side: str, T_world_target: np.ndarray, q_seed: np.ndarray,
                        rng: np.random.Generator, options: IKOptions | None = None) -> IKResult:
        """Like :meth:`solve_arm`, also moving the torso."""
        arm = self._arm(side)
        return self.solve(IKProblem(self.spec.joint_groups["torso"] + arm.joints, q_seed,
                                    ((arm.eef_frame, T_world_target),), options=options or IKOptions()), rng)

    def solve_bimanual(self, T_world_left: np.ndarray, T_world_right: np.ndarray, q_seed: np.ndarray,
                       rng: np.random.Generator, options: IKOptions | None = None) -> IKResult:
        """Both eef poses at once (a stacked 12-D task) with both arms and the torso."""
        left, right = self._arm("left"), self._arm("right")
        joints = self.spec.joint_groups["torso"] + left.joints + right.joints
        poses = ((left.eef_frame, T_world_left), (right.eef_frame, T_world_right))
        return self.solve(IKProblem(joints, q_seed, poses, options=options or IKOptions()), rng)

    def solve_look_at(self, point_world: np.ndarray, q_seed: np.ndarray, rng: np.random.Generator,
                      hold: dict[str, np.ndarray] | None = None, options: IKOptions | None = None) -> IKResult:
        """Aim the head camera's +x axis at ``point_world`` (m) with the torso, keeping it upright.

        ``hold`` maps arm sides to eef poses ``T_world_eef`` to keep; those arms move as needed.
        """
        hold = hold or {}
        joints = self.spec.joint_groups["torso"] + tuple(j for s in hold for j in self._arm(s).joints)
        poses = tuple((self._arm(s).eef_frame, T) for s, T in hold.items())
        point = np.asarray(point_world, dtype=float).reshape(3)
        return self.solve(IKProblem(joints, q_seed, poses, point, options or IKOptions()), rng)

    # ------------------------------------------------------------------ solver
    def solve(self, problem: IKProblem, rng: np.random.Generator) -> IKResult:
        """Solve ``problem``: the seed first, then up to ``max_restarts`` random restarts."""
        opt, chain = problem.options, self._chain(problem.joints)
        q_seed = np.array(problem.q_seed, dtype=float)
        pin.forwardKinematics(self.model, self.data, self._to_pin(q_seed))
        poses, far = [], ""
        for frame, T_world_target in problem.poses:
            a = chain.anchor(frame)
            T = np.asarray(T_world_target, dtype=float)
            if T.shape != (4, 4):
                raise ValueError(f"target of '{frame}' must be a 4x4 transform, got shape {T.shape}")
            T_red_target = a.T_red_root * self.data.oMi[a.root_joint].actInv(pin.SE3(T))
            dist = float(np.linalg.norm(T_red_target.translation - a.p_red_first))
            if dist > a.reach_m and not far:
                far = f"target {dist:.2f} m from {a.first_joint}, beyond reach {a.reach_m:.2f} m; "
            poses.append((a.frame_id, T_red_target))
        look = None
        if problem.look_at_world is not None:
            a = chain.anchor(self.spec.cameras[self.spec.head_camera].frame)
            look = (a.frame_id, a.T_red_root.act(self.data.oMi[a.root_joint].actInv(problem.look_at_world)))
        q_start = np.clip(q_seed[chain.q_index], chain.lower, chain.upper)
        best, iterations, restarts = _NONE, 0, 0
        while True:
            found, n = self._descend(chain, q_start, poses, look, opt)
            iterations += n
            best = min(best, found, key=lambda b: b.score)
            if best.score <= 1.0 or far or restarts == opt.max_restarts:
                break
            restarts += 1
            q_start = rng.uniform(chain.lower, chain.upper)
        q_out = q_seed.copy()
        q_out[chain.q_index] = best.q
        ok = best.score <= 1.0
        reason = "converged" if ok else (f"{far}residual {best.pos_err_m * 1e3:.1f} mm / "
                                         f"{math.degrees(best.rot_err_rad):.1f} deg after {restarts} restarts")
        return IKResult(ok, q_out, best.pos_err_m, best.rot_err_rad, iterations, restarts, reason)

    def _descend(self, chain: _Chain, q: np.ndarray, poses: list[tuple[int, pin.SE3]],
                 look: tuple[int, np.ndarray] | None, opt: IKOptions) -> tuple[_Best, int]:
        """One LM run from ``q``: the best iterate and the number of iterations."""
        model, data, lower, upper, w_rot = chain.model, chain.data, chain.lower, chain.upper, opt.rot_weight_m
        best, last_improved, at_limit = _NONE, 0, False
        for it in range(opt.max_iters):
            pin.computeJointJacobians(model, data, q)
            es, Js, pos_err, rot_err = [], [], 0.0, 0.0
            for fid, T_red_target in poses:
                T_frame_target = pin.updateFramePlacement(model, data, fid).actInv(T_red_target)
                e = pin.log6(T_frame_target).vector
                p = T_frame_target.translation
                pos_err = max(pos_err, math.sqrt(p.dot(p)))
                rot_err = max(rot_err, math.hypot(e[3], e[4], e[5]))
                J = pin.getFrameJacobian(model, data, fid, pin.LOCAL)
                e[3:] *= w_rot
                J[3:] *= w_rot
                es.append(e)
                Js.append(J)
            if look is not None:
                e, J, angle = _look_rows(model, data, look, opt.roll_weight)
                rot_err = max(rot_err, angle)
                es.append(e)
                Js.append(J)
            score = max(pos_err / opt.pos_tol_m, rot_err / opt.rot_tol_rad)
            if score < 0.99 * best.score:
                best, last_improved = _Best(score, q, pos_err, rot_err), it
            if score <= 1.0 or it - last_improved > opt.stall_iters:
                return best, it + 1
            e = es[0] if len(es) == 1 else np.concatenate(es)
            J = Js[0] if len(Js) == 1 else np.vstack(Js)
            if at_limit:
                g = J.T.dot(e)
                J = J * ~(((q <= lower) & (g < 0)) | ((q >= upper) & (g > 0)))
            lam = 0.5 * e.dot(e) + opt.lambda_min
            if J.shape[0] <= J.shape[1]:
                A = J.dot(J.T)
                A.flat[:: A.shape[0] + 1] += lam
                dq = J.T.dot(eigenpy.LLT(A).solve(e))
            else:
                A = J.T.dot(J)
                A.flat[:: A.shape[0] + 1] += lam
                dq = eigenpy.LLT(A).solve(J.T.dot(e))
            step = abs(dq).max()
            if step > opt.max_step_rad:
                dq *= opt.max_step_rad / step
            q_free = q + dq
            q = np.minimum(np.maximum(q_free, lower), upper)
            at_limit = bool((q != q_free).any())
        return best, opt.max_iters

    # ------------------------------------------------------------------ helpers
    def _to_pin(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (self._n,):
            raise ValueError(f"q must have shape ({self._n},) in spec.joint_names order, got {q.shape}")
        if self._identity:
            return q
        out = np.empty(self._n)
        out[self._pin_index] = q
        return out

    def _arm(self, side: str) -> ArmSpec:
        if side not in self.spec.arms:
            raise UnknownNameError("arm side", side, self.spec.arms)
        return self.spec.arms[side]

    def _check_joints(self, joints: tuple[str, ...] | list[str]) -> tuple[str, ...]:
        for j in joints:
            if j not in self.spec.joints:
                raise UnknownNameError("joint", j, self.spec.joint_names)
        return tuple(joints)

    def _chain(self, joints: tuple[str, ...]) -> _Chain:
        key = tuple(sorted(joints))
        if key not in self._chains:
            self._chains[key] = _Chain(self.model, self.spec, self._check_joints(joints))
        return self._chains[key]


def _look_rows(model: pin.Model, data: pin.Data, look: tuple[int, np.ndarray],
               roll_weight: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Look-at error rows (pointing y, z; weighted roll), their Jacobian and the pointing angle (rad).

    With p the point in the camera frame, u = p / |p| and (v, w) the camera's local twist,
    dp = p x w - v and du = (I - u u^T) dp / |p|; pointing wants u_y = u_z = 0 (u_x > 0). The roll
    is the world-z component R[2, 1] of the camera y axis, whose rate is w . (e_y x R[2, :]).
    """
    fid, p_red_point = look
    T_red_cam = pin.updateFramePlacement(model, data, fid)
    p = T_red_cam.actInv(p_red_point)
    r = math.sqrt(p.dot(p))
    u = p / r
    J6 = pin.getFrameJacobian(model, data, fid, pin.LOCAL)
    dp = pin.skew(p).dot(J6[3:]) - J6[:3]
    Ju = (dp - np.outer(u, u.dot(dp))) / r
    s = math.hypot(u[1], u[2])
    angle = math.atan2(s, u[0])
    gain = angle / s if s > 1e-12 else 0.0  # error magnitude = the angle, also beyond 90 degrees
    R = T_red_cam.rotation
    J_roll = np.array([R[2, 2], 0.0, -R[2, 0]]).dot(J6[3:])
    e = np.array([-gain * u[1], -gain * u[2], -roll_weight * R[2, 1]])
    return e, np.vstack([Ju[1:], roll_weight * J_roll]), angle
