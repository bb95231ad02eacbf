"""SAPIEN 3 (CPU PhysX 5, no rendering device) implementation of :class:`~momagen.sim_backends.base.SimBackend`.

Each instance owns its own ``sapien.Scene`` with one ``PhysxCpuSystem`` (no render system), made
afresh by every :meth:`SapienBackend.load_scene`; the world is built by
:mod:`momagen.sim_backends.sapien_build`. Cameras are rendered by a PyBullet mirror of the visual
shapes (:mod:`momagen.sim_backends.pybullet_mirror`, :attr:`SapienBackend.renderer`): SAPIEN's own
renderer needs a Vulkan device, and Debian 12's lavapipe is too old for it ("failed to find a
rendering device", SAPIEN 3.0.3). Body ids (segmentation, ray hits) are the mirror's: robot 0,
scene bodies 1..N in scene order, as in the PyBullet backend.

Joint control. Each controlled joint has a PhysX drive whose force is
``D * (gain * (target - q) - qd)``, with ``q`` at the start of the physics step and ``qd`` the new
velocity: it asks for the velocity ``gain * (target - q)``, like PyBullet's position motor, with
``D = effort / (0.05 * velocity limit)`` so that it saturates at the effort (the URDF's; the
gripper's ``max_force`` for fingers) when the velocity error exceeds 5 % of the limit; the URDF
velocity limit is PhysX's joint velocity limit too. PhysX drives are implicit: their force is
``K * (target - q') - C * qd`` with the position ``q' = q + qd * dt`` at the end of the step, so
the drive gets stiffness ``K = D * gain`` and damping ``C = D * (1 - gain * dt)``
(``joint_gain_per_s <= physics_hz`` keeps it >= 0). With ``C = D``, as first written, a joint
tracked with the lower bandwidth ``gain / (1 + gain * dt)`` and moved at most at
``1 / (1 + gain * dt)`` of its velocity limit: 0.6 at 40/s and 60 Hz; measured 0.316 m/s of the
base's 0.6 (PyBullet 0.60), so the base lagged 0.24 m behind the recorded one while replaying
tidy_table's source demo. A finger blocked by an object short of its target saturates at ``max_force``: that is the
squeeze, with no switching (PyBullet needs an explicit torque because its iterative motor only
reaches ~7 N). The two fingers of a closing gripper are kept symmetric by shifting drive force
from one to the other (:meth:`SapienBackend._centre_fingers`), in place of PyBullet's gear
constraint; measured in the grasp test, each finger then presses the lifted cup with 49-51 N of
the 60 N (PyBullet: 60 N within 15 %).

Differences from the PyBullet backend that PhysX imposes (measured in ``demo_room``):

* state is float32: positions read back within ~1e-7 of what was written (PyBullet: exact);
* a pair's friction is the average of the two materials' (PhysX's default combine mode, which
  SAPIEN does not expose), PyBullet's the product: cup on table 0.9 against 0.8, finger on cup
  1.25 against 1.5;
* ``contact_erp`` and ``rolling_friction`` have no PhysX counterpart and are ignored; torsional
  friction (``spinning_friction``, ``finger_spinning_friction``) becomes a contact patch radius
  of ``spinning / friction``;
* ``sleep_after_s`` is not honoured: PhysX sleeping is off, because its sleep state is not part of
  ``pack()`` and a restored run then differs (2 mm after 20 steps of squeezing the cup); every
  body is simulated every step (0.61 ms per control step in ``demo_room`` at 60 Hz with the robot
  moving, 0.84 ms with generation's settings (32 TGS position iterations, see below), 1.48 ms with
  those at 120 Hz; PyBullet 0.52, 0.96 and 1.82 ms; before the iteration cap SAPIEN took 1.96 and
  4.5 ms with generation's settings; ``benchmarks/bench_core.py``, medians of 5 interleaved repeats);
* contacts are those of the last physics step: after a teleport or a restore they are stale until
  the next :meth:`step` (PyBullet re-runs collision detection);
* the solver is TGS with ``solver_iterations`` position iterations, at most
  :data:`TGS_POSITION_ITERATIONS_MAX` (:func:`tgs_position_iterations`: TGS converges in far fewer
  than the PGS solver the generic count was sized for), and 1 velocity iteration;
  :meth:`SapienBackend.solver_settings` says what ran, and datasets record it (``solver``).

Save and restore: ``PhysxCpuSystem.pack()`` is exact, provided every branch resumes from the
unpacked blob, so :meth:`save_state` unpacks right after packing (as PyBullet's save rebuilds its
contact caches). Assisted-grasp drives are not part of the blob and are rebuilt on both branches.
Not matched (``tests/test_sim_backends.py``): a run restored from a state saved while the hand
still approaches the cup (5 steps before the fingers touch it) is 0.7 mm off once they touch, in
both grasp modes; restored from a state saved once the cup is squeezed, it repeats bit for bit.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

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
)
from momagen.sim_backends.pybullet_mirror import ROBOT_ID, PyBulletMirror
from momagen.sim_backends.sapien_build import build_body, import_sapien, load_robot, matrix_of, pose_of
from momagen.sim_backends.tiny_render import check_rays, check_view
from momagen.world.geometry import T_inv
from momagen.world.robot import RobotSpec
from momagen.world.scene import SceneSpec

_SCENE_TOKENS = itertools.count(1)
_TOUCH_TOLERANCE_M = 1e-3  # a contact point at most this far apart counts as touching
_SATURATION_SHARE = 0.05  # a drive saturates at a velocity error of this share of the joint's limit
_CENTRING_N_PER_M = 1.2e4  # force shifted between the two fingers per metre of asymmetry (60 N at 5 mm)
_GRIP_STIFFNESS = 1.0e5  # assisted grasp drive: N/m and N m/rad (saturating at assisted_max_force)
_GRIP_DAMPING = 1.0e3
_CONTACT_OFFSET_M = 0.01  # PhysX generates contacts this far before touching (its default)
_REFRESH_DT_S = 1e-6  # the physics step that brings ray casts and contacts up to date after a teleport
TGS_POSITION_ITERATIONS_MAX = 32
"""The most PhysX TGS position iterations a ``solver_iterations`` asks for (:func:`tgs_position_iterations`)."""


def tgs_position_iterations(solver_iterations: int) -> int:
    """PhysX TGS position iterations for the generic ``solver_iterations``, capped at
    :data:`TGS_POSITION_ITERATIONS_MAX`.

    ``solver_iterations`` was sized for PyBullet's projected Gauss-Seidel solver (generation's 100:
    fewer let its torso lag and its squeezed objects creep, see ``GenerationConfig``). PhysX's TGS
    converges in far fewer: with generation's settings, more than 32 change none of these measurably
    (``results/sapien/NOTES.md``, "Solver iterations"): the side grasp of ``demo_room``'s cup (each
    finger presses with 58-60 N at 32, 62 N at 100; fingers 0.19 mm into the wall against 0.01;
    assisted fingers push < 1 N at 32, 8 N at 28 and 32 N at 24); the cup carried while the base
    drives 1 m and turns 90 degrees (< 1.2 mm of slip in the hand from 16 to 100); the reach test's
    torso lag (0.003 rad against 0.002); the 4 source demos replaying to success (16 to 100) and
    pick_cup / tidy_table D0 generation. Each iteration costs about as much as the next: 100 took
    1.9 ms per control step at 60 Hz, 32 about 0.75 ms. Counts up to the cap (the default 20) are
    used as given."""
    return min(int(solver_iterations), TGS_POSITION_ITERATIONS_MAX)


@dataclass(frozen=True)
class _Native:
    """Exact SAPIEN state: the PhysX blob, the step count and the assisted grips (side, object, frame)."""

    blob: bytes
    step_count: int
    grips: tuple[tuple[str, str, np.ndarray], ...]


@dataclass
class _Grip:
    obj: str
    drive: Any
    T_palm_object: np.ndarray


class SapienBackend(SimBackend):
    """SAPIEN CPU PhysX backend; ``articulation``, ``system`` and :meth:`link` are exposed for
    SAPIEN-specific code and tests."""

    name = "sapien"
    renderer: ClassVar[str] = "pybullet_mirror"
    """What renders the cameras: a PyBullet TinyRenderer mirror of the SAPIEN poses."""
    save_changes_run = True  # a save resumes from the blob it packed (see the module docstring)

    @classmethod
    def solver_settings(cls, config: BackendConfig) -> dict[str, Any]:
        return {"engine": "physx", "solver": "tgs", "position_iterations": tgs_position_iterations(config.solver_iterations),
                "velocity_iterations": 1}

    def __init__(self, robot: RobotSpec, config: BackendConfig | None = None) -> None:
        super().__init__(robot, config)
        self._sapien, self._physx = import_sapien()
        self._closed = False
        self.system: Any = None
        self._world: Any = None
        self.articulation: Any = None
        self._mirror: PyBulletMirror | None = None
        self._scene_token = 0
        self._step_count = 0
        self._grips: dict[str, _Grip] = {}
        self._stale = True  # the robot or a body was moved by hand since the last physics step
        self._contact_dt = 1.0 / self.config.physics_hz  # duration of the step the contacts come from
        self._prepare_action_map()

    # ---------------------------------------------------------------- lifecycle
    def close(self) -> None:
        if self._mirror is not None:
            self._mirror.close()
        self._mirror = None
        self._grips = {}
        self.articulation = self._world = self.system = None
        self._scene = None
        self._closed = True

    def load_scene(self, scene: SceneSpec) -> None:
        if self._closed:
            raise MomagenError("sapien backend: load_scene after close()")
        if self.robot.name in scene.names:
            raise SpecError("<scene>", f"bodies.{self.robot.name}",
                            f"a body may not be named like the robot ('{self.robot.name}')")
        sapien, physx, cfg = self._sapien, self._physx, self.config
        # Global settings, read when a system is made.
        physx.set_scene_config(gravity=np.array([0.0, 0.0, cfg.gravity], dtype=np.float32), enable_tgs=True,
                               enable_pcm=True, bounce_threshold=2.0, enable_enhanced_determinism=True)
        physx.set_body_config(solver_position_iterations=tgs_position_iterations(cfg.solver_iterations),
                              solver_velocity_iterations=1,
                              sleep_threshold=0.0)  # never sleep: see the module docstring
        physx.set_shape_config(contact_offset=_CONTACT_OFFSET_M, rest_offset=0.0)
        system = physx.PhysxCpuSystem()
        world = sapien.Scene([system])
        world.set_timestep(1.0 / cfg.physics_hz)
        articulation = load_robot(world, self.robot, cfg)
        bodies = {b.name: build_body(world, b, cfg) for b in scene.bodies}
        if self._mirror is not None:
            self._mirror.close()
        self._mirror = PyBulletMirror(self.robot, scene)
        self.system, self._world, self.articulation = system, world, articulation
        self._entities = {name: e for name, (e, _) in bodies.items()}
        self._components = {name: c for name, (_, c) in bodies.items()}
        self._dynamic = [b.name for b in scene.bodies if not b.is_static]
        self._ids = dict(self._mirror.body_ids)
        self._id_names = {i: n for n, i in self._ids.items()} | {ROBOT_ID: self.robot.name}
        self._setup_joints()
        # (body, link) names of every PhysX component, looked up by the component itself (SAPIEN hands
        # out the same Python object for a component as long as it is referenced, as here).
        self._component_names: dict[Any, tuple[str, str]] = {
            link: (self.robot.name, link.name) for link in self._links.values()}
        self._component_names.update({c: (c.entity.name, c.entity.name) for c in self._components.values()})
        self._dynamic_components = {self._components[n]: n for n in self._dynamic}
        self._grips = {}
        self._scene = scene
        self._scene_token = next(_SCENE_TOKENS)
        self._step_count = 0
        self.set_robot_q(self.robot.keyframe_q(scene.robot_keyframe, scene.robot_base_xyyaw))

    def _setup_joints(self) -> None:
        """Drives, velocity limits and finger tendons (see the module docstring)."""
        spec, cfg, art = self.robot, self.config, self.articulation
        active = list(art.get_active_joints())
        by_name = {j.name: k for k, j in enumerate(active)}
        missing = [j for j in spec.joint_names if j not in by_name]
        if missing:
            raise MomagenError(f"sapien backend: the articulation of {spec.urdf_path} lacks joints {missing}")
        self._dof = len(active)
        self._qidx = np.array([by_name[j] for j in spec.joint_names])
        self._joints = [active[k] for k in self._qidx]
        self._links = {link.name: link for link in art.get_links()}
        fingers = {j for arm in spec.arms.values() for j in arm.gripper_joints}
        for joint in active:
            joint.set_friction(0.0)
            if joint.name not in spec.joint_names:  # movable joints outside every group stay passive
                joint.set_drive_properties(0.0, 0.0, 0.0)
                continue
            urdf = spec.joints[joint.name]
            force = spec.gripper.max_force if joint.name in fingers else urdf.effort
            damping = force / (_SATURATION_SHARE * urdf.velocity)  # D of the module docstring
            gain = cfg.joint_gain_per_s
            joint.set_drive_properties(damping * gain, damping * (1.0 - gain / cfg.physics_hz), force, "force")
            joint.set_max_velocity(urdf.velocity)
        self._finger_links = {side: [self._links[link] for link in arm.finger_links] for side, arm in spec.arms.items()}
        self._finger_link_names = {side: {link: link.name for link in links} for side, links in self._finger_links.items()}
        self._finger_pos = {side: [spec.joint_names.index(j) for j in arm.gripper_joints]
                            for side, arm in spec.arms.items()}
        # The fingers' drive gains as PhysX holds them, set again with each new force limit.
        self._finger_gains = {k: (self._joints[k].stiffness, self._joints[k].damping)
                              for pos in self._finger_pos.values() for k in pos}
        self._finger_force: dict[int, float] = {}  # the force limit last given to each finger's drive

    # ---------------------------------------------------------------- stepping
    def _prepare_action_map(self) -> None:
        """:meth:`SimBackend._prepare_action_map`, and the largest target step per physics step."""
        super()._prepare_action_map()
        spec = self.robot
        self._max_step = spec.velocity_limits() / self.config.joint_gain_per_s
        self._min_step = -self._max_step
        self._gripper_cmd = {side: -1.0 for side in spec.arms}
        g = spec.gripper
        self._close_sign = 1.0 if g.open >= g.closed else -1.0  # +1 when opening increases a finger joint

    @property
    def time_s(self) -> float:
        return self._step_count * self.control_dt

    def step(self, action: np.ndarray) -> None:
        a = self.check_action(action)
        self.scene  # noqa: B018 - raises if no scene is loaded
        # An assisted grip holds its fingers where they closed on the object (see _attach).
        self._targets = self._targets_of(a, self._grips if self.config.assisted_hold_fingers else ())
        if self.config.grasp_mode == "assisted":
            for side in [s for s in self._grips if self._gripper_cmd[s] <= 0.0]:
                self._release(side)
        for _ in range(self.config.substeps):
            q = self.joint_positions()
            self._send_targets(clip=True, q=q)
            self._centre_fingers(q)
            self.system.step()
        self._step_count += 1
        self._stale, self._contact_dt = False, 1.0 / self.config.physics_hz
        if self.config.grasp_mode == "assisted":
            for side, cmd in self._gripper_cmd.items():
                if cmd > 0.0 and side not in self._grips:
                    obj = self._touched_by_all_fingers(side)
                    if obj is not None and obj not in {g.obj for g in self._grips.values()}:
                        self._attach(side, obj)

    def _tiny_step(self) -> None:
        self.system.set_timestep(_REFRESH_DT_S)
        self.system.step()
        self.system.set_timestep(1.0 / self.config.physics_hz)

    def _resume(self, blob: bytes) -> None:
        """Continue from ``blob``: unpack it, step 1 us (fresh contacts and ray-cast poses, see
        :meth:`_refresh`) and unpack it again. The run that follows depends on the blob alone: it
        repeats bit for bit whatever ran before (PhysX's sleep state is not in the blob, which is why
        sleeping is off; with it on, a restored run was 2 mm off after 20 steps of squeezing the cup)."""
        self.system.unpack(blob)
        self._tiny_step()
        self.system.unpack(blob)
        self._stale, self._contact_dt = False, _REFRESH_DT_S
        self._finger_force = {}  # set them again, whatever the blob holds

    def _refresh(self) -> None:
        """Bring ray casts and contacts up to date after a teleport, without changing the state.

        PhysX moves an articulation's links in its scene-query structure only when it simulates
        (after ``set_qpos`` a ray still hits the robot where it was), and contacts are those found by
        the last step. A 1 us step from the packed state, then unpacking it, updates both; the run
        that follows is unchanged (the blob determines it; see the save/restore test)."""
        if not self._stale:
            return
        blob = self.system.pack()
        self._tiny_step()
        self.system.unpack(blob)
        self._stale, self._contact_dt = False, _REFRESH_DT_S
        self._finger_force = {}

    def _centre_fingers(self, q: np.ndarray) -> None:
        """Keep the two fingers of a closing parallel gripper symmetric, as PyBullet's gear constraint
        does: the finger further open pushes harder by ``_CENTRING_N_PER_M`` times the asymmetry, the
        other softer by as much (total squeeze unchanged). A PhysX fixed tendon on ``q1 - q2`` was
        tried and does not do it: the squeezed cup of the grasp test still drifts until one finger
        rests on its open limit, and the squeeze falls to 30 N."""
        force = self.robot.gripper.max_force
        for side, pos in self._finger_pos.items():
            if len(pos) != 2:
                continue
            shift = 0.0
            if self._gripper_cmd[side] > -1.0:  # closing or holding: centre (opening needs no help)
                shift = float(min(force, max(-force, _CENTRING_N_PER_M * (q[pos[0]] - q[pos[1]]) * self._close_sign)))
            for k, f in zip(pos, (force + shift, force - shift)):
                if self._finger_force.get(k) != f:  # an open gripper's stay the same step after step
                    self._joints[k].set_drive_properties(*self._finger_gains[k], f, "force")
                    self._finger_force[k] = f

    def _send_targets(self, clip: bool = False, q: np.ndarray | None = None) -> None:
        """Drive targets: the joint targets, or with ``clip`` no further from the current position
        (``q``, read here if not given) than the velocity limit over the gain, so that the drive asks
        for at most the limit."""
        targets = self._targets
        if clip:
            q = self.joint_positions() if q is None else q
            targets = q + np.minimum(np.maximum(targets - q, self._min_step), self._max_step)
        for joint, target in zip(self._joints, targets.tolist()):
            joint.set_drive_target(target)

    # ---------------------------------------------------------------- grasping
    def _touched_by_all_fingers(self, side: str) -> str | None:
        """The dynamic body every finger link of ``side`` touches (largest total normal force wins).

        The finger-body pairs of :meth:`contacts` (``distance`` and ``normal_force`` computed alike),
        read without building every contact of the robot: this runs twice per recorded step."""
        fingers, dynamic = self._finger_link_names[side], self._dynamic_components
        touching: dict[str, dict[str, float]] = {f: {} for f in fingers.values()}
        self._refresh()
        dt = self._contact_dt
        for contact in self.system.get_contacts():
            c0, c1 = contact.bodies
            if c0 in fingers and c1 in dynamic:
                per, obj = touching[fingers[c0]], dynamic[c1]
            elif c1 in fingers and c0 in dynamic:
                per, obj = touching[fingers[c1]], dynamic[c0]
            else:
                continue
            for point in contact.points:
                if float(point.separation) <= _TOUCH_TOLERANCE_M:
                    per[obj] = per.get(obj, 0.0) + abs(float(np.dot(point.impulse, point.normal))) / dt
        common = set.intersection(*(set(t) for t in touching.values()))
        if not common:
            return None
        return max(sorted(common), key=lambda n: sum(t[n] for t in touching.values()))

    def _attach(self, side: str, obj: str, T_palm_object: np.ndarray | None = None, hold_fingers: bool = True) -> None:
        """Hold ``obj`` on the palm of ``side`` with a drive (at its current pose unless ``T_palm_object``
        is given); with ``hold_fingers`` (and ``assisted_hold_fingers``) the fingers stop where they are."""
        palm = self._links[self.arm(side).palm_link]
        if T_palm_object is None:
            T_palm_object = T_inv(matrix_of(palm.entity_pose)) @ self.object_pose(obj)
        drive = self._physx.PhysxDriveComponent(self._components[obj])
        drive.parent = palm
        drive.pose_in_parent = pose_of(T_palm_object)
        drive.pose_in_child = self._sapien.Pose()
        limit = self.config.assisted_max_force
        for axis in ("x", "y", "z"):
            getattr(drive, f"set_drive_property_{axis}")(_GRIP_STIFFNESS, _GRIP_DAMPING, limit)
        drive.set_drive_property_slerp(_GRIP_STIFFNESS, _GRIP_DAMPING, limit)
        drive.set_drive_target(self._sapien.Pose())
        self._entities[obj].add_component(drive)
        self._grips[side] = _Grip(obj, drive, np.array(T_palm_object, dtype=float))
        # The drive carries the object: the fingers stop squeezing and hold where they touch it.
        if hold_fingers and self.config.assisted_hold_fingers:
            pos = self._finger_pos[side]
            self._targets[pos] = self.joint_positions()[pos]
            self._send_targets()

    def _release(self, side: str) -> None:
        grip = self._grips.pop(side)
        self._entities[grip.obj].remove_component(grip.drive)

    def held_object(self, side: str) -> str | None:
        self.arm(side)
        if self.config.grasp_mode == "assisted":
            grip = self._grips.get(side)
            return grip.obj if grip else None
        return self._touched_by_all_fingers(side)

    # ---------------------------------------------------------------- state reads
    def link(self, name: str) -> Any:
        """The SAPIEN articulation link component of a URDF link of the robot."""
        self.scene  # noqa: B018 - raises if no scene is loaded
        if name not in self._links:
            raise UnknownNameError("link", name, self._links)
        return self._links[name]

    def _check_body(self, name: str) -> None:
        self.scene  # noqa: B018 - raises if no scene is loaded
        if name not in self._entities:
            raise UnknownNameError("body", name, self._entities)

    def object_id(self, name: str) -> int:
        self._check_body(name)
        return self._ids[name]

    @property
    def robot_id(self) -> int:
        return ROBOT_ID

    def joint_positions(self) -> np.ndarray:
        self.scene  # noqa: B018 - raises if no scene is loaded
        return np.asarray(self.articulation.get_qpos(), dtype=float)[self._qidx]

    def joint_velocities(self) -> np.ndarray:
        self.scene  # noqa: B018 - raises if no scene is loaded
        return np.asarray(self.articulation.get_qvel(), dtype=float)[self._qidx]

    def link_pose(self, link: str) -> np.ndarray:
        return matrix_of(self.link(link).entity_pose)

    def object_pose(self, name: str) -> np.ndarray:
        self._check_body(name)
        return matrix_of(self._entities[name].get_pose())

    def _names(self, component: Any) -> tuple[str, str]:
        """(body, link) names of a PhysX component: the robot and a URDF link, or a scene body twice."""
        names = self._component_names.get(component)
        if names is not None:
            return names
        if isinstance(component, self._physx.PhysxArticulationLinkComponent):
            return self.robot.name, component.name
        name = component.entity.name
        return name, name

    def contacts(self, body_a: str | None = None, body_b: str | None = None) -> list[Contact]:
        for name in (body_a, body_b):
            if name is not None and name != self.robot.name:
                self._check_body(name)
        self._refresh()
        dt = self._contact_dt
        out = []
        for contact in self.system.get_contacts():
            (a, la), (b, lb) = (self._names(c) for c in contact.bodies)
            # PhysX's normal points from the second body towards the first; its point lies between them.
            sign = 1.0
            if (body_a is not None and a != body_a) or (body_a is None and body_b is not None and b != body_b):
                a, la, b, lb, sign = b, lb, a, la, -1.0
            if (body_a is not None and a != body_a) or (body_b is not None and b != body_b):
                continue
            for point in contact.points:
                normal = point.normal  # each read of a point's field copies it out of PhysX
                n = sign * np.asarray(normal, dtype=float)
                force = abs(float(np.dot(point.impulse, normal))) / dt
                sep = float(point.separation)
                # The point sits on the second body's surface; move it onto body A's.
                pos = np.asarray(point.position, dtype=float) + (n * sep if sign > 0 else 0.0)
                out.append(Contact(a, la, b, lb, pos, n, sep, force))
        return out

    # ---------------------------------------------------------------- writes
    def set_robot_q(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        q = self.check_q(q)
        qd = np.zeros_like(q) if qd is None else self.check_q(qd)
        self.scene  # noqa: B018 - raises if no scene is loaded
        art = self.articulation
        full_q = np.asarray(art.get_qpos(), dtype=np.float32).copy()
        full_qd = np.zeros(self._dof, dtype=np.float32)
        full_q[self._qidx] = q
        full_qd[self._qidx] = qd
        art.set_qpos(full_q)
        art.set_qvel(full_qd)
        self._stale = True
        self._targets = q.copy()
        for _, side, idx in self._gripper_slots:
            self._gripper_cmd[side] = self.finger_command(float(np.mean(q[idx])))
        self._send_targets()
        for side, grip in self._grips.items():
            self._reset_body(grip.obj, self.link_pose(self.arm(side).palm_link) @ grip.T_palm_object)

    def _reset_body(self, name: str, T_world_body: np.ndarray) -> None:
        self._entities[name].set_pose(pose_of(T_world_body))
        self._stale = True
        if name in self._dynamic:
            component = self._components[name]
            component.set_linear_velocity(np.zeros(3, dtype=np.float32))
            component.set_angular_velocity(np.zeros(3, dtype=np.float32))
            component.wake_up()

    def set_object_pose(self, name: str, T_world_body: np.ndarray) -> None:
        self._check_body(name)
        T = np.asarray(T_world_body, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise MomagenError(f"set_object_pose('{name}'): expected a finite 4x4 transform, got shape {T.shape}")
        for side in [s for s, g in self._grips.items() if g.obj == name]:
            self._release(side)
        self._reset_body(name, T)

    # ---------------------------------------------------------------- state
    def save_state(self) -> SimState:
        self.scene  # noqa: B018 - raises if no scene is loaded
        native = _Native(self.system.pack(), self._step_count,
                         tuple((side, g.obj, g.T_palm_object.copy()) for side, g in self._grips.items()))
        state = SimState(
            backend=self.name, scene_token=self._scene_token, time_s=self.time_s, q=self.joint_positions(),
            qd=self.joint_velocities(), object_poses={name: self.object_pose(name) for name in self._entities},
            joint_targets=self._targets.copy(), gripper_cmd=tuple(self._gripper_cmd[s] for s in self.robot.arms),
            attachments=tuple(Attachment(side, obj, T.copy()) for side, obj, T in native.grips), native=native)
        # Continue from the unpacked blob, so that going on now and restoring later start alike.
        self.restore_state(state)
        return state

    def restore_state(self, state: SimState) -> None:
        if state.backend != self.name or state.scene_token != self._scene_token or not isinstance(
                state.native, _Native):
            raise MomagenError("restore_state: this state was saved by another backend or before the last load_scene")
        native: _Native = state.native
        for side in list(self._grips):
            self._release(side)
        self._resume(native.blob)
        for side, obj, T_palm_object in native.grips:  # finger targets come back with the state
            self._attach(side, obj, T_palm_object, hold_fingers=False)
        self._targets = state.joint_targets.copy()
        self._gripper_cmd = dict(zip(self.robot.arms, state.gripper_cmd))
        self._step_count = native.step_count
        self._send_targets()

    # ---------------------------------------------------------------- sensing
    def render_view(self, T_world_camera: np.ndarray, fov_y_deg: float, width: int, height: int,
                    near: float = 0.05, far: float = 10.0, window: Window | None = None) -> CameraImage:
        check_view(T_world_camera, width, height)
        assert self._mirror is not None
        self._mirror.pose(self.joint_positions(), {name: self.object_pose(name) for name in self._entities})
        return self._mirror.render_view(T_world_camera, fov_y_deg, width, height, near, far, window)

    def ray_cast(self, origins: np.ndarray, ends: np.ndarray) -> RayHits:
        o, e = check_rays(origins, ends)
        self.scene  # noqa: B018 - raises if no scene is loaded
        self._refresh()
        n = len(o)
        hit = np.zeros(n, dtype=bool)
        body = np.full(n, -1, dtype=int)
        fraction = np.ones(n)
        position = e.copy()
        normal = np.zeros((n, 3))
        delta = e - o
        length = np.linalg.norm(delta, axis=1)
        direction = (delta / np.where(length > 0, length, 1.0)[:, None]).astype(np.float32)
        origin32 = o.astype(np.float32)
        raycast, names, ids = self.system.raycast, self._names, self._ids
        for k in np.flatnonzero(length > 0).tolist():
            result = raycast(origin32[k], direction[k], float(length[k]))
            if result is None:
                continue
            name, _ = names(result.component)
            hit[k] = True
            body[k] = ROBOT_ID if name == self.robot.name else ids[name]
            fraction[k] = min(1.0, float(result.distance) / length[k])
            position[k] = o[k] + delta[k] * fraction[k]
            normal[k] = result.normal
        return RayHits(hit, body, fraction, position, normal)
