"""PyBullet (DIRECT mode, CPU) implementation of :class:`~momagen.sim_backends.base.SimBackend`.

Each instance owns its own physics client (every call passes ``physicsClientId``), so several
backends can live in one process. The robot's URDF is loaded with a fixed root; its base moves by
position control of the base joints like any other joint. Each scene body becomes one multibody
built from its primitive shapes, with the centre of mass and inertia of
:func:`~momagen.sim_backends.base.mass_properties`; PyBullet reports and sets a body's pose at
its centre of mass, so every pose read or write converts to the BodySpec frame.

Grasping: a finger closes under position control at its URDF speed; once every finger of a
gripper touches the same dynamic body short of its target, the gripper squeezes it: the finger
motors are switched off and a joint torque of ``max_force`` pushes each finger. (A position motor
pressing on an object only gets what PyBullet's iterative solver converges to in its iterations,
about iterations * finger mass * finger speed * physics rate = 7 N here, and the held object
creeps; an applied torque is balanced exactly.) The two fingers of a parallel gripper are coupled
by a gear constraint, so a squeezed object cannot drift to one joint limit, and finger contacts
keep friction anchors and some torsional friction.

Things about PyBullet that this module works around:

* ``setJointMotorControlArray`` has no ``maxVelocity``; a joint motor keeps the velocity clamp of an
  earlier ``setJointMotorControl2`` call, so the URDF velocity limits are set once per joint at load
  and every step sends one array call. Without it the motors ignore the URDF limits.
  (``changeDynamics(maxJointVelocity=...)`` looks per joint but sets one clamp for the whole body.)
* The motor's position gain is per physics step (it asks for ``kp * error / dt``), so the config
  gives a bandwidth in 1/s and the gain is derived from the physics rate.
* Collision and visual shape arrays keep only their first 16 shapes (a longer visual array
  crashes the process): bodies with more shapes carry the rest on fixed links.
* A multibody whose base inertial frame is rotated gets its collision shapes misplaced, so the
  inertial frames are kept axis-aligned.
* Bullet caches contact points between steps (a persistent manifold per body pair gains about
  one point per step, up to four, with its friction anchors), and ``saveState``/``restoreState``
  do not bring them back faithfully (a compound body's contact manifolds are all restored from
  the first saved one); sleep timers cannot be read or set at all. Emptying the caches instead
  costs a held object every point but one per finger: a plate pinched by its rim tilts in the
  hand, and put_dishes_away's source demo, replayed with a save and restore every 97 steps,
  dropped plate_b 0.32 m off the stack. So a save is the exact joint and body states, the
  backend's own state and the journal of every call that changed the run since the load (steps,
  teleports, put-backs); it never changes the run. A restore after steps loads the scene again
  and makes those calls again, which gives the saved run bit for bit, caches and sleep included
  (Bullet is deterministic), at the cost of re-simulating the steps since the load (measured with
  assisted plates: put_dishes_away D0 and tidy_table D1 attempts restore at most once, to step 0
  or about half way; with physical plates one put_dishes_away attempt restored 16 times).
  A restore with no physics step since its save (a teleport undone) only puts back what moved,
  with no step and no collision detection, so the run goes on exactly as if nothing had been done
  when no body moved and the robot touched nothing: :attr:`PyBulletBackend.pass_repeats` says
  whether the run since the load is still what its actions give. The samplers' looks never touch
  the run: they are taken in a second client (:meth:`PyBulletBackend.looking`).
* Resting bodies sleep (``BackendConfig.sleep_after_s``; :mod:`momagen.sim_backends.pybullet_sleep`).
* ``rayTestBatch`` returns one result fewer than asked for a batch of exactly its maximum size,
  and refuses larger ones: rays go in chunks one smaller.
* Only the TinyRenderer works without a GPU (EGL renders blank images); shadows are off. It
  samples pixels half a pixel off their centres, which the projection matrix compensates
  (:mod:`momagen.sim_backends.tiny_render`).
"""

from __future__ import annotations

import itertools
import weakref
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pybullet as p

from momagen.errors import MomagenError, SpecError, UnknownNameError
from momagen.sim_backends.base import (
    Attachment,
    BackendConfig,
    CameraImage,
    Contact,
    RayHits,
    SimBackend,
    SimState,
    Window,
    check_shapes,
    mass_properties,
    shapes_volume,
)
from momagen.sim_backends.pybullet_sleep import Sleepers
from momagen.sim_backends.tiny_render import check_rays, render_tiny
from momagen.world.bodies import BodySpec, Shape
from momagen.world.geometry import T_inv, make_T, matrix_to_quat
from momagen.world.robot import RobotSpec
from momagen.world.scene import SceneSpec

_SCENE_TOKENS = itertools.count(1)
_TOUCH_TOLERANCE_M = 1e-3  # a contact point at most this far apart counts as touching
_MAX_SHAPES = 16  # PyBullet shape arrays keep only 16 shapes (and a longer visual array crashes)
_VISUAL_LINK_MASS_SHARE = 1e-3  # mass share of a link that carries only visual shapes
_SQUEEZE_SHORT_M = 1e-3  # a finger this far short of its target while touching an object squeezes it
_RUNAWAY_SPEED_FACTOR = 2.0  # a squeezing finger faster than this times its URDF speed has lost its object
_GEAR_ERP = 0.8  # share of a finger asymmetry corrected per step (0.2 leaves a cup 8 mm off-centre)
_GEOM = {"box": p.GEOM_BOX, "cylinder": p.GEOM_CYLINDER, "sphere": p.GEOM_SPHERE}


@dataclass(frozen=True)
class _Body:
    uid: int
    spec: BodySpec
    T_body_com: np.ndarray
    T_com_body: np.ndarray


@dataclass(frozen=True)
class _Grip:
    """An assisted-grasp constraint and the exact frames (palm COM frame -> object COM frame) it was made with."""

    obj: str
    constraint: int
    frame_pos: tuple[float, float, float]
    frame_quat: tuple[float, float, float, float]


@dataclass(frozen=True)
class _Native:
    """Exact PyBullet state: (q, qd) of every movable joint, (pos, quat, lin, ang) of every body's
    centre-of-mass frame, attachments with their constraint frames, in creation order."""

    step_count: int
    squeezing: frozenset[str]
    joints: tuple[tuple[float, float], ...]
    bodies: tuple[tuple[tuple[float, ...], ...], ...]
    grips: tuple[tuple[str, str, tuple[float, ...], tuple[float, ...]], ...]
    epoch: int = -1  # the backend's epoch at the save: equal now means no step or restore since
    sleep: tuple = ()  # the Sleepers' bookkeeping at the save
    robot_in_contact: bool = True  # whether the robot touched anything at the save
    journal: tuple = ()  # every call that changed the run from the load to the save (see restore_state)


def _disconnect(client: int) -> None:
    if p.isConnected(physicsClientId=client):
        p.disconnect(physicsClientId=client)


class PyBulletBackend(SimBackend):
    """PyBullet backend (DIRECT; GUI when ``config.gui``). ``client``, ``robot_uid``, :meth:`body_uid` and :meth:`link_index`
    are exposed for PyBullet-specific code and tests."""

    name = "pybullet"
    renderer = "pybullet_tiny"
    exact_restore = True  # by re-running the calls since the load (see restore_state)

    @classmethod
    def solver_settings(cls, config: BackendConfig) -> dict[str, Any]:
        return {"engine": "bullet", "solver": "sequential_impulse", "iterations": config.solver_iterations}

    def __init__(self, robot: RobotSpec, config: BackendConfig | None = None) -> None:
        super().__init__(robot, config)
        self.client: int = p.connect(p.GUI if self.config.gui else p.DIRECT)
        self._finalizer = weakref.finalize(self, _disconnect, self.client)
        self.robot_uid = -1
        self._scene_token = 0
        self._bodies: dict[str, _Body] = {}
        self._uid_names: dict[int, str] = {}
        self._link_index: dict[str, int] = {}
        self._link_names: dict[int, str] = {}
        self._grips: dict[str, _Grip] = {}
        self._step_count = 0
        self._epoch = 0  # +1 at every load, control step and full restore (see restore_state)
        self._plain = True  # see pass_repeats
        self._journal: list[tuple] = []  # every call that changed the run since the load
        self._query: PyBulletBackend | None = None  # the world looks are taken in (see looking)
        self._query_token = 0  # the scene token of this backend's load that the query world holds
        self._prepare_action_map()

    # ---------------------------------------------------------------- lifecycle
    @property
    def _connected(self) -> bool:
        return self._finalizer.alive

    def close(self) -> None:
        if self._query is not None:
            self._query.close()
        self._finalizer()
        self._scene = None

    def load_scene(self, scene: SceneSpec) -> None:
        if not self._connected:
            raise MomagenError("pybullet backend: load_scene after close()")
        if self.robot.name in scene.names:
            raise SpecError("<scene>", f"bodies.{self.robot.name}",
                            f"a body may not be named like the robot ('{self.robot.name}')")
        self._build(scene)
        self._scene_token = next(_SCENE_TOKENS)

    def _build(self, scene: SceneSpec) -> None:
        """The world of ``scene`` as a load leaves it (the scene token is the caller's)."""
        cid, cfg = self.client, self.config
        p.resetSimulation(physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=1.0 / cfg.physics_hz, numSubSteps=0,
                                    numSolverIterations=cfg.solver_iterations, deterministicOverlappingPairs=1,
                                    contactERP=cfg.contact_erp, physicsClientId=cid)
        p.setGravity(0.0, 0.0, cfg.gravity, physicsClientId=cid)
        self._grips = {}
        self._load_robot()
        self._bodies = {b.name: self._build_body(b) for b in scene.bodies}
        self._uid_names = {b.uid: name for name, b in self._bodies.items()}
        self._uid_names[self.robot_uid] = self.robot.name
        self._dynamic_uids = {b.uid for b in self._bodies.values() if not b.spec.is_static}
        self._sleepers = Sleepers(cid, self._dynamic_uids, round(cfg.sleep_after_s * cfg.control_hz))
        self._scene = scene
        self._step_count = 0
        self._epoch += 1
        self._plain = True
        self.set_robot_q(self.robot.keyframe_q(scene.robot_keyframe, scene.robot_base_xyyaw))
        self._journal = []
        # Ray casts right after loading miss parts of bodies until the broadphase has run once.
        p.performCollisionDetection(physicsClientId=self.client)

    def _load_robot(self) -> None:
        cid, spec, cfg = self.client, self.robot, self.config
        # Implicit cylinders: without the flag Bullet turns URDF cylinders into polygon hulls whose
        # surfaces sit 0.5-0.8 mm off the planning world's exact cylinders.
        flags = p.URDF_USE_INERTIA_FROM_FILE | p.URDF_USE_IMPLICIT_CYLINDER
        if cfg.self_collision:
            flags |= p.URDF_USE_SELF_COLLISION | p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
        self.robot_uid = uid = p.loadURDF(str(spec.urdf_path), useFixedBase=True, flags=flags, physicsClientId=cid)
        self._link_names = {-1: p.getBodyInfo(uid, physicsClientId=cid)[0].decode()}
        joint_index = {}
        for i in range(p.getNumJoints(uid, physicsClientId=cid)):
            info = p.getJointInfo(uid, i, physicsClientId=cid)
            joint_index[info[1].decode()] = i
            self._link_names[i] = info[12].decode()
        self._link_index = {name: i for i, name in self._link_names.items()}
        self._movable = [i for n, i in joint_index.items() if n in spec.joints]
        for a, b in spec.collision_ignore:
            p.setCollisionFilterPair(uid, uid, self._link_index[a], self._link_index[b], 0, physicsClientId=cid)
        names = spec.joint_names
        fingers = {j for arm in spec.arms.values() for j in arm.gripper_joints}
        self._jidx = [joint_index[j] for j in names]
        self._forces = [spec.gripper.max_force if j in fingers else spec.joints[j].effort for j in names]
        self._kp = [cfg.joint_gain_per_s / cfg.physics_hz] * len(names)
        self._fingers = {side: ([joint_index[j] for j in arm.gripper_joints],
                                [names.index(j) for j in arm.gripper_joints]) for side, arm in spec.arms.items()}
        for i, j in zip(self._jidx, names):  # the clamp persists through later array calls
            p.setJointMotorControl2(uid, i, p.POSITION_CONTROL, targetPosition=0.0, force=0.0,
                                    maxVelocity=spec.joints[j].velocity, physicsClientId=cid)
        for arm in spec.arms.values():
            if len(arm.gripper_joints) == 2:  # a parallel gripper: the fingers mirror each other
                a, b = (joint_index[j] for j in arm.gripper_joints)
                gear = p.createConstraint(uid, a, uid, b, p.JOINT_GEAR, [0.0, 1.0, 0.0], [0.0, 0.0, 0.0],
                                          [0.0, 0.0, 0.0], physicsClientId=cid)
                p.changeConstraint(gear, gearRatio=-1.0, erp=_GEAR_ERP, maxForce=spec.gripper.max_force,
                                   physicsClientId=cid)
        free = [i for n, i in joint_index.items() if n in spec.joints and n not in spec.joint_names]
        if free:  # movable joints outside every group are left passive
            p.setJointMotorControlArray(uid, free, p.VELOCITY_CONTROL, forces=[0.0] * len(free), physicsClientId=cid)
        for arm in spec.arms.values():
            for link in arm.finger_links:
                p.changeDynamics(uid, self._link_index[link], lateralFriction=cfg.finger_friction,
                                 spinningFriction=cfg.finger_spinning_friction, frictionAnchor=1, physicsClientId=cid)

    def _build_body(self, body: BodySpec) -> _Body:
        """One multibody per BodySpec; shapes beyond the 16 of a shape array go on fixed links.

        Dynamic bodies use reduced coordinates even when rigid: maximal-coordinate ones step
        faster, but a restored state does not repeat exactly with them. Static bodies, which have
        no dynamic state, use the cheaper maximal coordinates."""
        check_shapes(body)
        cid, cfg = self.client, self.config
        colliding = [s for s in body.shapes if s.collide]
        col_chunks = [colliding[i:i + _MAX_SHAPES] for i in range(0, len(colliding), _MAX_SHAPES)]
        vis_chunks = [body.shapes[i:i + _MAX_SHAPES] for i in range(0, len(body.shapes), _MAX_SHAPES)]
        parts = [(col_chunks[k] if k < len(col_chunks) else [], vis_chunks[k] if k < len(vis_chunks) else [])
                 for k in range(max(len(col_chunks), len(vis_chunks), 1))]
        total_v = shapes_volume(colliding or body.shapes)
        masses = []
        for col, vis in parts:
            share = shapes_volume(col) / total_v if col else _VISUAL_LINK_MASS_SHARE
            masses.append(mass_properties(replace(body, shapes=tuple(col or vis), mass=body.mass * share)))
        col_ids = [self._shape_array(col, "collision") if col else -1 for col, _ in parts]
        vis_ids = [self._shape_array(vis, "visual") if vis else -1 for _, vis in parts]
        T = np.asarray(body.T_world_body, dtype=float)
        links = masses[1:]
        uid = p.createMultiBody(
            baseMass=masses[0].mass, baseCollisionShapeIndex=col_ids[0], baseVisualShapeIndex=vis_ids[0],
            basePosition=T[:3, 3].tolist(), baseOrientation=matrix_to_quat(T[:3, :3]).tolist(),
            baseInertialFramePosition=masses[0].T_body_com[:3, 3].tolist(),
            baseInertialFrameOrientation=matrix_to_quat(masses[0].T_body_com[:3, :3]).tolist(),
            linkMasses=[m.mass for m in links], linkCollisionShapeIndices=col_ids[1:],
            linkVisualShapeIndices=vis_ids[1:],
            linkPositions=[[0.0, 0.0, 0.0]] * len(links), linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * len(links),
            linkInertialFramePositions=[m.T_body_com[:3, 3].tolist() for m in links],
            linkInertialFrameOrientations=[matrix_to_quat(m.T_body_com[:3, :3]).tolist() for m in links],
            linkParentIndices=[0] * len(links), linkJointTypes=[p.JOINT_FIXED] * len(links),
            linkJointAxis=[[0.0, 0.0, 1.0]] * len(links), useMaximalCoordinates=not links and body.is_static,
            physicsClientId=cid)
        for link, mp in zip(range(-1, len(links)), masses):
            dynamics = dict(lateralFriction=body.friction, restitution=0.0)
            if body.is_static:
                dynamics.update(rollingFriction=cfg.rolling_friction, spinningFriction=cfg.spinning_friction)
            else:
                dynamics.update(mass=mp.mass, localInertiaDiagonal=mp.inertia_diag.tolist())
            p.changeDynamics(uid, link, physicsClientId=cid, **dynamics)
        T_body_com = make_T(masses[0].T_body_com[:3, 3], matrix_to_quat(masses[0].T_body_com[:3, :3]))
        return _Body(uid, body, T_body_com, T_inv(T_body_com))

    def _shape_array(self, shapes: list[Shape], prefix: str) -> int:
        """A PyBullet collision or visual shape array (at most 16 shapes) in the body frame."""
        args = dict(shapeTypes=[_GEOM[s.kind] for s in shapes],
                    radii=[s.size[0] if s.kind != "box" else 0.0 for s in shapes],
                    halfExtents=[[v / 2 for v in s.size] if s.kind == "box" else [0.0, 0.0, 0.0] for s in shapes],
                    lengths=[s.size[1] if s.kind == "cylinder" else 0.0 for s in shapes],
                    physicsClientId=self.client)
        args[f"{prefix}FramePositions"] = [s.T_body_shape[:3, 3].tolist() for s in shapes]
        args[f"{prefix}FrameOrientations"] = [matrix_to_quat(s.T_body_shape[:3, :3]).tolist() for s in shapes]
        if prefix == "collision":
            return p.createCollisionShapeArray(**args)
        return p.createVisualShapeArray(rgbaColors=[list(s.rgba) for s in shapes], **args)

    # ---------------------------------------------------------------- stepping
    def _prepare_action_map(self) -> None:
        """:meth:`SimBackend._prepare_action_map`, and the joints' velocity limits."""
        super()._prepare_action_map()
        spec = self.robot
        self._speed_limit = spec.velocity_limits()
        self._gripper_cmd = {side: -1.0 for side in spec.arms}
        self._squeezing: set[str] = set()
        g = spec.gripper
        self._squeeze_sign = 1.0 if g.closed >= g.open else -1.0

    @property
    def time_s(self) -> float:
        return self._step_count * self.control_dt

    def step(self, action: np.ndarray) -> None:
        a = self.check_action(action).copy()
        self.scene  # noqa: B018 - raises if no scene is loaded
        self._journal.append(("step", a))
        # An assisted grip holds its fingers where they closed on the object (see _attach).
        self._targets = self._targets_of(a, self._grips if self.config.assisted_hold_fingers else ())
        if self.config.grasp_mode == "assisted":
            for side in [s for s in self._grips if self._gripper_cmd[s] <= 0.0]:
                self._release(side)
        self._send_targets()
        cid, uid = self.client, self.robot_uid
        for _ in range(self.config.substeps):
            squeezing = bool(self._squeezing)
            self._apply_squeeze()  # a joint torque lasts one physics step
            p.stepSimulation(physicsClientId=cid)
            if squeezing:
                self._stop_runaway_fingers()
        self._step_count += 1
        self._epoch += 1
        self._update_squeeze()
        if self.config.grasp_mode == "assisted":
            for side, cmd in self._gripper_cmd.items():
                if cmd > 0.0 and side not in self._grips:
                    obj = self._touched_by_all_fingers(side)
                    if obj is not None and obj not in {g.obj for g in self._grips.values()}:
                        self._attach(side, obj)
        self._sleepers.update(uid, [self._bodies[g.obj].uid for g in self._grips.values()])

    def _send_targets(self) -> None:
        forces = self._forces
        if self._squeezing:  # a squeezing finger's position motor is off; the squeeze torque acts alone
            forces = list(forces)
            for side in self._squeezing:
                for i in self._fingers[side][1]:
                    forces[i] = 0.0
        p.setJointMotorControlArray(self.robot_uid, self._jidx, p.POSITION_CONTROL,
                                    targetPositions=self._targets.tolist(), forces=forces,
                                    positionGains=self._kp, physicsClientId=self.client)

    def _stop_runaway_fingers(self) -> bool:
        """End the squeeze of a gripper whose object is gone (a finger closing faster than its URDF
        speed) and put a finger that overshot its joint limit in that physics step back on it."""
        cid, uid, stopped = self.client, self.robot_uid, False
        for side in list(self._squeezing):
            joints, pos = self._fingers[side]
            states = p.getJointStates(uid, joints, physicsClientId=cid)
            if all(abs(s[1]) <= self._speed_limit[k] * _RUNAWAY_SPEED_FACTOR for s, k in zip(states, pos)):
                continue
            self._squeezing.discard(side)
            stopped = True
            for i, k, s in zip(joints, pos, states):
                q = min(max(s[0], self._lower[k]), self._upper[k])
                if q != s[0]:
                    p.resetJointState(uid, i, q, 0.0, physicsClientId=cid)
        if stopped:
            self._send_targets()
        return stopped

    def _update_squeeze(self) -> None:
        """Switch each gripper between position control and squeezing (see the module docstring):
        it squeezes while every finger touches the same dynamic body short of its target."""
        if not self._squeezing and all(cmd <= -1.0 for cmd in self._gripper_cmd.values()):
            return  # every gripper commanded fully open: none can start squeezing
        before = set(self._squeezing)
        q = self.joint_positions()
        now = set()
        for side, (_, pos) in self._fingers.items():
            if side in self._grips and self.config.assisted_hold_fingers:
                continue
            short = np.all(self._squeeze_sign * (self._targets[pos] - q[pos]) > _SQUEEZE_SHORT_M)
            if short and self._gripper_cmd[side] > -1.0 and self._touched_by_all_fingers(side) is not None:
                now.add(side)
        self._squeezing = now
        if now != before:
            self._send_targets()

    # ---------------------------------------------------------------- grasping
    def _touched_by_all_fingers(self, side: str) -> str | None:
        """The dynamic body every finger link of ``side`` touches (largest total normal force wins)."""
        common: dict[int, float] | None = None
        for link in self.arm(side).finger_links:
            li, touching = self._link_index[link], {}
            for c in p.getContactPoints(bodyA=self.robot_uid, linkIndexA=li, physicsClientId=self.client):
                other = c[2] if (c[1] == self.robot_uid and c[3] == li) else c[1]
                if other in self._dynamic_uids and c[8] <= _TOUCH_TOLERANCE_M:
                    touching[other] = touching.get(other, 0.0) + c[9]
            common = touching if common is None else {u: f + common[u] for u, f in touching.items() if u in common}
            if not common:
                return None
        return self._uid_names[max(common, key=common.__getitem__)] if common else None

    def _attach(self, side: str, obj: str, frame: tuple[tuple, tuple] | None = None) -> None:
        cid, palm = self.client, self._link_index[self.arm(side).palm_link]
        body = self._bodies[obj]
        if frame is None:
            com_pos, com_quat = p.getLinkState(self.robot_uid, palm, computeForwardKinematics=1,
                                               physicsClientId=cid)[:2]
            obj_pos, obj_quat = p.getBasePositionAndOrientation(body.uid, physicsClientId=cid)
            inv_pos, inv_quat = p.invertTransform(com_pos, com_quat)
            frame = p.multiplyTransforms(inv_pos, inv_quat, obj_pos, obj_quat)
        constraint = p.createConstraint(self.robot_uid, palm, body.uid, -1, p.JOINT_FIXED, [0.0, 0.0, 0.0],
                                        parentFramePosition=frame[0], childFramePosition=[0.0, 0.0, 0.0],
                                        parentFrameOrientation=frame[1], childFrameOrientation=[0.0, 0.0, 0.0, 1.0],
                                        physicsClientId=cid)
        p.changeConstraint(constraint, maxForce=self.config.assisted_max_force, physicsClientId=cid)
        self._grips[side] = _Grip(obj, constraint, tuple(frame[0]), tuple(frame[1]))
        # The constraint carries the object: the fingers stop squeezing and hold where they touch it.
        # (Squeezing on against a constrained object pushes the fingers through a thin wall, and on
        # release they are stuck inside it.)
        if self.config.assisted_hold_fingers:
            pos = self._fingers[side][1]
            self._targets[pos] = self.joint_positions()[pos]
            self._squeezing.discard(side)
            self._send_targets()

    def _release(self, side: str) -> None:
        grip = self._grips.pop(side)
        p.removeConstraint(grip.constraint, physicsClientId=self.client)

    def held_object(self, side: str) -> str | None:
        self.arm(side)
        if self.config.grasp_mode == "assisted":
            grip = self._grips.get(side)
            return grip.obj if grip else None
        return self._touched_by_all_fingers(side)

    # ---------------------------------------------------------------- state reads
    def link_index(self, link: str) -> int:
        """PyBullet link index of a URDF link of the robot (-1 for the root link)."""
        if link not in self._link_index:
            raise UnknownNameError("link", link, self._link_index)
        return self._link_index[link]

    def _body(self, name: str) -> _Body:
        if name not in self._bodies:
            raise UnknownNameError("body", name, self._bodies)
        return self._bodies[name]

    def body_uid(self, name: str) -> int:
        """PyBullet body unique id of a scene body."""
        return self._body(name).uid

    def object_id(self, name: str) -> int:
        return self._body(name).uid

    @property
    def robot_id(self) -> int:
        return self.robot_uid

    def _joint_states(self) -> list:
        self.scene  # noqa: B018 - raises if no scene is loaded
        return p.getJointStates(self.robot_uid, self._jidx, physicsClientId=self.client)

    def joint_positions(self) -> np.ndarray:
        return np.array([s[0] for s in self._joint_states()])

    def joint_velocities(self) -> np.ndarray:
        return np.array([s[1] for s in self._joint_states()])

    def link_pose(self, link: str) -> np.ndarray:
        index = self.link_index(link)
        cid, uid = self.client, self.robot_uid
        if index >= 0:
            state = p.getLinkState(uid, index, computeForwardKinematics=1, physicsClientId=cid)
            return make_T(state[4], state[5])
        pos, quat = p.getBasePositionAndOrientation(uid, physicsClientId=cid)
        local = p.getDynamicsInfo(uid, -1, physicsClientId=cid)[3:5]
        return make_T(pos, quat) @ T_inv(make_T(local[0], local[1]))

    def object_pose(self, name: str) -> np.ndarray:
        body = self._body(name)
        pos, quat = p.getBasePositionAndOrientation(body.uid, physicsClientId=self.client)
        return make_T(pos, quat) @ body.T_com_body

    def contacts(self, body_a: str | None = None, body_b: str | None = None) -> list[Contact]:
        ua, ub = (None if n is None else self._uid(n) for n in (body_a, body_b))
        query = {k: v for k, v in (("bodyA", ua), ("bodyB", ub)) if v is not None}
        if ua is None and ub is not None:
            query = {"bodyA": ub}
        out = []
        for c in p.getContactPoints(physicsClientId=self.client, **query):
            a, b, la, lb, pa, pb, n = c[1], c[2], c[3], c[4], c[5], c[6], np.array(c[7])
            if (ua is not None and a != ua) or (ua is None and ub is not None and b != ub):
                a, b, la, lb, pa, pb, n = b, a, lb, la, pb, pa, -n
            if ub is not None and b != ub:
                continue
            out.append(Contact(self._uid_names[a], self._link_name(a, la), self._uid_names[b], self._link_name(b, lb),
                               np.array(pa), n, float(c[8]), float(c[9])))
        return out

    def _uid(self, name: str) -> int:
        return self.robot_uid if name == self.robot.name else self._body(name).uid

    def _link_name(self, uid: int, link: int) -> str:
        return self._link_names[link] if uid == self.robot_uid else self._uid_names[uid]

    # ---------------------------------------------------------------- writes
    def set_robot_q(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        q = self.check_q(q).copy()
        qd = np.zeros_like(q) if qd is None else self.check_q(qd).copy()
        self.scene  # noqa: B018 - raises if no scene is loaded
        self._journal.append(("q", q, qd))
        cid, uid = self.client, self.robot_uid
        carried = {side: (g, T_inv(self.link_pose(self.arm(side).palm_link)) @ self.object_pose(g.obj))
                   for side, g in self._grips.items()}
        for i, value, rate in zip(self._jidx, q.tolist(), qd.tolist()):
            p.resetJointState(uid, i, value, rate, physicsClientId=cid)
        self._targets = q.copy()
        self._squeezing = set()
        for _, side, idx in self._gripper_slots:
            self._gripper_cmd[side] = self.finger_command(float(np.mean(q[idx])))
        self._send_targets()
        for side, (grip, T_palm_obj) in carried.items():
            self._reset_body(self._bodies[grip.obj], self.link_pose(self.arm(side).palm_link) @ T_palm_obj)

    def _reset_body(self, body: _Body, T_world_body: np.ndarray) -> None:
        T_world_com = T_world_body @ body.T_body_com
        p.resetBasePositionAndOrientation(body.uid, T_world_com[:3, 3].tolist(),
                                          matrix_to_quat(T_world_com[:3, :3]).tolist(), physicsClientId=self.client)
        p.resetBaseVelocity(body.uid, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=self.client)

    def set_object_pose(self, name: str, T_world_body: np.ndarray) -> None:
        body = self._body(name)
        T = np.asarray(T_world_body, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise MomagenError(f"set_object_pose('{name}'): expected a finite 4x4 transform, got shape {T.shape}")
        self._journal.append(("pose", name, T.copy()))
        for side in [s for s, g in self._grips.items() if g.obj == name]:
            self._release(side)
        if self._squeezing:  # the squeezed object may be gone: close on position control again
            self._squeezing.clear()
            self._send_targets()
        self._reset_body(body, T)
        self._sleepers.wake(body.uid)

    # ---------------------------------------------------------------- state
    def save_state(self) -> SimState:
        self.scene  # noqa: B018 - raises if no scene is loaded
        cid, uid = self.client, self.robot_uid
        native = _Native(self._step_count, frozenset(self._squeezing), self._joint_states(),
                         tuple(self._body_state(b.uid) for b in self._bodies.values()), self._grip_frames(),
                         self._epoch, self._sleepers.bookkeeping(),
                         bool(p.getContactPoints(bodyA=uid, physicsClientId=cid)), tuple(self._journal))
        state = SimState(
            backend=self.name, scene_token=self._scene_token, time_s=self.time_s, q=self.joint_positions(),
            qd=self.joint_velocities(),
            object_poses={name: self.object_pose(name) for name in self._bodies},
            joint_targets=self._targets.copy(), gripper_cmd=tuple(self._gripper_cmd[s] for s in self.robot.arms),
            attachments=tuple(Attachment(side, g.obj, T_inv(self.link_pose(self.arm(side).palm_link))
                                         @ self.object_pose(g.obj)) for side, g in self._grips.items()),
            native=native)
        return state

    def restore_state(self, state: SimState) -> None:
        if state.backend != self.name or state.scene_token != self._scene_token or not isinstance(
                state.native, _Native):
            raise MomagenError("restore_state: this state was saved by another backend or before the last load_scene")
        native: _Native = state.native
        if native.epoch == self._epoch:  # nothing stepped since the save: put back only what moved
            self._put_back(state)
            return
        # Bullet's contact caches (manifolds, friction anchors) and sleep timers cannot be saved or
        # set, so the run is rebuilt: the scene loaded again and every call up to the save made
        # again, which gives the saved run bit for bit (Bullet is deterministic), caches included.
        self._build(self.scene)
        for call in native.journal:
            if call[0] == "step":
                self.step(call[1])
            elif call[0] == "q":
                self.set_robot_q(call[1], call[2])
            elif call[0] == "pose":
                self.set_object_pose(call[1], call[2])
            else:
                self._put_back(call[1])
        if self._joint_states() != native.joints or any(
                self._body_state(b.uid) != saved for b, saved in zip(self._bodies.values(), native.bodies)):
            raise MomagenError("pybullet backend: re-running the calls since the load did not give the saved "
                               "state (a call that changes the run is missing from the journal)")

    def _put_back(self, state: SimState) -> None:
        """Undo what was done since ``state`` was saved with no physics step in between (a sampler's
        teleport): only what differs is reset (see :meth:`_put_state`)."""
        native: _Native = state.native
        bodies_moved, robot_moved = self._put_state(state, changed_only=True)
        self._plain = self._plain and not bodies_moved and not (robot_moved and native.robot_in_contact)
        self._sleepers.put_back(native.sleep)
        self._journal.append(("put", replace(state, native=replace(native, journal=()))))  # not nested

    @property
    def pass_repeats(self) -> bool:
        return self._plain

    @contextmanager
    def looking(self) -> Iterator[SimBackend]:
        """Looks are taken in a second PyBullet client holding the same scene (loaded at the first
        look after each load), into which the robot, the bodies and the assisted grips are copied at
        every look (only what differs is reset). A look here, even put back exactly, would remove
        the broadphase pairs of everything it pulled apart, and with them their contact manifolds
        (a held plate's friction points), and the run would change; there it changes nothing.
        Its renders count in this backend's ``render_s``."""
        query = self._query
        if query is None:
            query = self._query = PyBulletBackend(self.robot, replace(self.config, gui=False))
        if self._query_token != self._scene_token:
            query.load_scene(self.scene)
            self._query_token = self._scene_token
            if (query.robot_uid, [b.uid for b in query._bodies.values()]) != (
                    self.robot_uid, [b.uid for b in self._bodies.values()]):
                raise MomagenError("pybullet backend: the query world numbered the scene's bodies differently")
        query._put_state(self.save_state(), changed_only=True)
        render_s = query.render_s
        try:
            yield query
        finally:
            self.render_s += query.render_s - render_s

    def _put_state(self, state: SimState, changed_only: bool = False) -> tuple[bool, bool]:
        """Every joint, body, grip and command of ``state`` (no physics step, no collision detection).

        With ``changed_only`` (a restore with no step since its save: a sampler's look undone) only
        the joints and bodies that differ are reset and the grips remade only if they changed, so
        Bullet's contact caches and the sleep flags of the bodies not moved stay those of the save;
        the run then goes on bit for bit as if nothing had been done, provided no body moved and the
        robot touched nothing (measured: pick_cup D0's passes equal their open-loop replays). A body
        teleported and put back, or a robot moved while in contact, changes Bullet's broadphase (the
        pair order) and the run slightly (0.24 mm in tidy_table D1). Returns whether a body or grip,
        and whether a robot joint, was reset."""
        native: _Native = state.native
        cid, uid = self.client, self.robot_uid
        regrip = not changed_only or self._grip_frames() != native.grips
        if regrip:
            for side in list(self._grips):
                self._release(side)
        bodies_moved, robot_moved = changed_only and regrip, False  # a remade grip counts as a body moved
        now = self._joint_states() if changed_only else ((None, None),) * len(self._movable)
        for i, saved, current in zip(self._movable, native.joints, now):
            if current != saved:
                robot_moved = True
                p.resetJointState(uid, i, *saved, physicsClientId=cid)
        for body, saved in zip(self._bodies.values(), native.bodies):
            if not changed_only or self._body_state(body.uid) != saved:
                bodies_moved = True
                pos, quat, lin, ang = saved
                p.resetBasePositionAndOrientation(body.uid, pos, quat, physicsClientId=cid)
                p.resetBaseVelocity(body.uid, lin, ang, physicsClientId=cid)
        if regrip:
            for side, obj, pos, quat in native.grips:
                self._attach(side, obj, (pos, quat))
        self._targets = state.joint_targets.copy()
        self._gripper_cmd = dict(zip(self.robot.arms, state.gripper_cmd))
        self._step_count = native.step_count
        self._squeezing = set(native.squeezing)
        self._send_targets()
        return bodies_moved, robot_moved

    def _joint_states(self) -> tuple[tuple[float, float], ...]:
        """(q, qd) of every movable joint of the robot, exactly as Bullet holds them."""
        return tuple((s[0], s[1]) for s in p.getJointStates(self.robot_uid, self._movable, physicsClientId=self.client))

    def _body_state(self, uid: int) -> tuple[tuple[float, ...], ...]:
        """(position, quaternion, linear, angular velocity) of body ``uid``'s centre-of-mass frame."""
        return (p.getBasePositionAndOrientation(uid, physicsClientId=self.client)
                + p.getBaseVelocity(uid, physicsClientId=self.client))

    def _grip_frames(self) -> tuple[tuple[str, str, tuple[float, ...], tuple[float, ...]], ...]:
        """The assisted grips as (side, object, constraint frame position, quaternion)."""
        return tuple((side, g.obj, g.frame_pos, g.frame_quat) for side, g in self._grips.items())

    def _apply_squeeze(self) -> None:
        """The squeeze torques for the next physics step (they last one step; see :meth:`step`)."""
        squeeze = [i for side in self._squeezing for i in self._fingers[side][0]]
        if squeeze:
            p.setJointMotorControlArray(self.robot_uid, squeeze, p.TORQUE_CONTROL,
                                        forces=[self._squeeze_sign * self.robot.gripper.max_force] * len(squeeze),
                                        physicsClientId=self.client)

    # ---------------------------------------------------------------- sensing
    def render_view(self, T_world_camera: np.ndarray, fov_y_deg: float, width: int, height: int,
                    near: float = 0.05, far: float = 10.0, window: Window | None = None) -> CameraImage:
        return render_tiny(self.client, T_world_camera, fov_y_deg, width, height, near, far, window)

    def ray_cast(self, origins: np.ndarray, ends: np.ndarray) -> RayHits:
        o, e = check_rays(origins, ends)
        # rayTestBatch silently drops the last ray of a batch of exactly MAX_RAY_INTERSECTION_BATCH_SIZE.
        batch, results = p.MAX_RAY_INTERSECTION_BATCH_SIZE - 1, []
        for start in range(0, len(o), batch):
            results += p.rayTestBatch(o[start:start + batch].tolist(), e[start:start + batch].tolist(),
                                      physicsClientId=self.client)
        if not results:
            return RayHits(np.zeros(0, bool), np.zeros(0, int), np.zeros(0), e.copy(), np.zeros_like(e))
        ids, _, fractions, positions, normals = zip(*results)
        body = np.array(ids, dtype=int)
        hit = body >= 0
        fraction = np.where(hit, np.array(fractions, dtype=float), 1.0)
        position = np.where(hit[:, None], np.array(positions, dtype=float), e)
        normal = np.where(hit[:, None], np.array(normals, dtype=float), 0.0)
        return RayHits(hit, body, fraction, position, normal)

