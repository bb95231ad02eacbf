"""The one narrow interface between momagen and a physics simulator.

Everything above this layer (replay, data generation, rendering of datasets, tests) talks to a
:class:`SimBackend` and to the plain frozen dataclasses of this module, never to a simulator's
own API, so that another engine (SAPIEN's CPU PhysX, which simulates but cannot render without a
GPU) can be added without changing a caller.

Conventions:

* joint vectors follow ``robot.joint_names`` order (base x, y in m and yaw in rad first);
* an action follows ``robot.action_layout``: absolute base (x, y, yaw) targets in the world,
  absolute torso and arm joint targets, and one gripper command per hand in [-1, 1]
  (-1 open, +1 closed);
* poses are 4x4 transforms ``T_world_frame``; a body's frame is the one of its
  :class:`~momagen.world.bodies.BodySpec` (bottom centre), a link's is its URDF link frame;
* cameras use the body convention (+x forward, +y left, +z up); images use the pinhole
  convention of :meth:`~momagen.world.robot.CameraSpec.intrinsics` (u right, v down, principal point
  at the image centre).
"""

from __future__ import annotations

import abc
import math
import time
from collections.abc import Container, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from momagen.errors import MomagenError, SpecError, UnknownNameError
from momagen.world.bodies import BodySpec, Shape
from momagen.world.robot import ArmSpec, RobotSpec
from momagen.world.scene import SceneSpec

GRASP_MODES = ("physical", "assisted")
Window = tuple[int, int, int, int]
"""Part of an image: (row, column, rows, columns) of its top-left pixel and its size."""


class ActionError(MomagenError, ValueError):
    """An action or joint vector of the wrong shape or with non-finite values."""


@dataclass(frozen=True)
class BackendConfig:
    """Simulation settings shared by every backend (a backend ignores what it cannot honour).

    The defaults were measured in ``demo_room`` with PyBullet (see the test and the module
    docstring of :mod:`momagen.sim_backends.pybullet_backend`).
    """

    control_hz: float = 30.0
    """Rate of :meth:`SimBackend.step` (Hz); one control step holds one action."""
    physics_hz: float = 60.0
    """Physics rate (Hz); must be an integer multiple of ``control_hz``. Measured in ``demo_room``
    with PyBullet: at 60 Hz with 20 solver iterations a lifted cup stays upright in the hand
    (< 1 degree; a 0.6 kg one < 3 degrees while the base drives) and a control step takes
    0.7-0.9 ms with the robot moving and every body awake (0.5-0.6 ms once the objects standing
    on furniture sleep, see ``sleep_after_s``; 1.4-2.3 ms while it squeezes an object); 120 and
    240 Hz hold no better and cost about 2x and 4x."""
    grasp_mode: str = "physical"
    """``physical``: objects are held by finger friction only. ``assisted``: additionally, a fixed
    joint attaches the object to the palm while the gripper is commanded closed and every finger
    link touches it."""
    gravity: float = -9.81
    """Acceleration along world z (m/s^2)."""
    solver_iterations: int = 20
    """Constraint-solver iterations per physics step. Fewer let a squeezed object creep: while the
    base drives, a 0.6 kg cup slips out of the hand with 10, pivots 10 degrees with 15, 2 with 20.
    More make the torso track (see ``GenerationConfig.solver_iterations``, 100 while generating)
    but make the physical squeeze erratic: the scripted demo's side grasp throws the cup off the
    table with 100 at 2 of 6 grasp depths tried (0 and 2 cm short of the cup's centre) and with 60
    at its own depth (0), and holds it at all 4 depths tried (0 to 3 cm) with 20."""
    contact_erp: float = 0.5
    """Fraction of a contact's penetration removed per physics step (0-1]; higher keeps squeezing
    fingers from sinking into thin walls."""
    joint_gain_per_s: float = 40.0
    """Joint tracking bandwidth (1/s): each motor asks for velocity gain * (target - q), clipped to
    the URDF velocity limit, with at most the URDF effort."""
    finger_friction: float = 1.5
    """Coulomb friction of the finger links (a pair uses the product with the other body's)."""
    rolling_friction: float = 0.0
    """Rolling-resistance coefficient (m) given to static bodies (floors, furniture). 0.01 stops a
    bottle rolling at 0.3 m/s within 3 cm (0 lets it roll 2.4 m; handled cups do not roll), but it
    adds two solver rows per resting contact, +0.3 ms per control step in ``demo_room``, so it is
    off by default. PyBullet combines a pair as ``r_a * mu_b + mu_a * r_b``: on static bodies only,
    robot-object contacts stay free of these rows."""
    spinning_friction: float = 0.002
    """Torsional friction coefficient (m) about the contact normal, given to static bodies like
    ``rolling_friction`` (cheap: one row per contact)."""
    finger_spinning_friction: float = 0.02
    """Torsional friction coefficient (m) of the finger links (resists an object pivoting about the
    grasp axis)."""
    self_collision: bool = True
    """Collide robot links with each other (adjacent links and ``collision_ignore`` pairs skipped)."""
    gui: bool = False
    """Open the simulator's own window (needs a display; used by ``tools/teleop.py``)."""
    assisted_max_force: float = 400.0
    """Largest force (N) the assisted-grasp joint applies to keep the object on the palm."""
    assisted_hold_fingers: bool = True
    """Once the assisted-grasp joint holds an object, the fingers stop squeezing and hold where they
    touched it (squeezing on pushes them through a thin wall, and on release they stay stuck in it)."""
    sleep_after_s: float = 0.5
    """A dynamic body at rest this long (s), with no robot link touching it, sleeps until something
    awake moves it: it is not simulated meanwhile, which removes most of the cost of objects standing
    on furniture (PyBullet: see ``momagen/sim_backends/pybullet_sleep.py``). 0 keeps every body awake."""

    def __post_init__(self) -> None:
        where = "BackendConfig"
        for name in ("control_hz", "physics_hz", "joint_gain_per_s", "assisted_max_force"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise SpecError(where, name, f"must be a positive number, got {value!r}")
        ratio = self.physics_hz / self.control_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise SpecError(where, "physics_hz", f"must be an integer multiple of control_hz ({self.control_hz}), "
                                                 f"got {self.physics_hz}")
        if self.joint_gain_per_s > self.physics_hz:
            raise SpecError(where, "joint_gain_per_s", f"must not exceed physics_hz ({self.physics_hz}), "
                                                       f"got {self.joint_gain_per_s}")
        if self.grasp_mode not in GRASP_MODES:
            raise SpecError(where, "grasp_mode", f"must be one of {', '.join(GRASP_MODES)}, got {self.grasp_mode!r}")
        if not (isinstance(self.gravity, (int, float)) and math.isfinite(self.gravity)):
            raise SpecError(where, "gravity", f"must be a finite number (m/s^2), got {self.gravity!r}")
        if not (isinstance(self.contact_erp, (int, float)) and 0.0 < self.contact_erp <= 1.0):
            raise SpecError(where, "contact_erp", f"must be in (0, 1], got {self.contact_erp!r}")
        if not (isinstance(self.solver_iterations, int) and self.solver_iterations >= 1):
            raise SpecError(where, "solver_iterations", f"must be an integer >= 1, got {self.solver_iterations!r}")
        for name in ("finger_friction", "rolling_friction", "spinning_friction", "finger_spinning_friction",
                     "sleep_after_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise SpecError(where, name, f"must be a number >= 0, got {value!r}")

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        return int(round(self.physics_hz / self.control_hz))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "BackendConfig") -> BackendConfig:
        """Strict merge over the defaults: an unknown key is a :class:`SpecError` listing the valid ones."""
        valid = {f.name for f in fields(cls)}
        unknown = set(data) - valid
        if unknown:
            raise SpecError(where, sorted(unknown)[0], f"unknown setting; valid ones are {', '.join(sorted(valid))}")
        return cls(**data)

    @classmethod
    def from_recorded(cls, data: dict[str, Any], where: str = "BackendConfig") -> BackendConfig:
        """The config a recording ran with, from the complete :meth:`to_dict` it stored: a setting it
        lacks was added after it was written and takes the value that behaves as before it existed
        (:data:`RECORDED_BEFORE`), so that old demos still replay exactly."""
        return cls.from_dict({**RECORDED_BEFORE, **data}, where)


RECORDED_BEFORE: dict[str, Any] = {"sleep_after_s": 0.0, "assisted_hold_fingers": False}
"""Settings added to :class:`BackendConfig` after recordings were made, with the value each
recording without it ran with."""


@dataclass(frozen=True)
class Contact:
    """One contact point. ``link_*`` is a URDF link name for the robot, the body name otherwise.

    ``position`` (m, world) lies on body A; ``normal`` (unit, world) points from B towards A;
    ``distance`` (m) is negative when the bodies interpenetrate; ``normal_force`` in N.
    """

    body_a: str
    link_a: str
    body_b: str
    link_b: str
    position: np.ndarray
    normal: np.ndarray
    distance: float
    normal_force: float


@dataclass(frozen=True, eq=False)
class RayHits:
    """Results of N rays. Misses have ``body_id`` -1, ``fraction`` 1, ``position`` the ray end
    and a zero ``normal``. ``fraction`` is the hit distance over the ray length."""

    hit: np.ndarray  # (N,) bool
    body_id: np.ndarray  # (N,) int
    fraction: np.ndarray  # (N,) float
    position: np.ndarray  # (N, 3) m, world
    normal: np.ndarray  # (N, 3) unit, world


@dataclass(frozen=True, eq=False)
class CameraImage:
    """One rendered view.

    ``rgb`` (H, W, 3) uint8; ``depth_m`` (H, W) float32, distance along the optical axis (+x of the
    camera body frame) in m, ``far`` where nothing was hit; ``segmentation`` (H, W) int32 body ids
    (:meth:`SimBackend.object_id`, :attr:`SimBackend.robot_id`), -1 for background; ``K`` the 3x3
    pinhole matrix; ``T_world_camera`` the camera body frame (+x forward, +z up).
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    segmentation: np.ndarray
    K: np.ndarray
    T_world_camera: np.ndarray


@dataclass(frozen=True)
class Attachment:
    """An assisted-grasp attachment: ``obj`` held by the palm of arm ``side``.

    ``T_palm_object`` maps the object's body frame to the palm link's URDF frame."""

    side: str
    obj: str
    T_palm_object: np.ndarray


@dataclass(frozen=True, eq=False)
class SimState:
    """A full snapshot: physics plus the backend's own state (motor targets, gripper commands,
    attachments). Only valid for the backend and scene load that produced it.

    The readable fields are informative copies; ``native`` is what the backend restores from.
    """

    backend: str
    scene_token: int
    time_s: float
    q: np.ndarray
    qd: np.ndarray
    object_poses: dict[str, np.ndarray]
    joint_targets: np.ndarray
    gripper_cmd: tuple[float, float]
    attachments: tuple[Attachment, ...]
    native: Any = field(default=None, repr=False)


@dataclass(frozen=True)
class MassProperties:
    """Mass (kg), centre-of-mass frame ``T_body_com`` (axes parallel to the body's) and the diagonal
    of the inertia tensor about it in those axes (kg m^2), for uniform density over the colliding
    shapes. Products of inertia are dropped: PyBullet misplaces the collision shapes of a multibody
    whose base inertial frame is rotated, so the frame stays axis-aligned."""

    mass: float
    T_body_com: np.ndarray
    inertia_diag: np.ndarray


def _shape_volume_inertia(kind: str, size: tuple[float, ...]) -> tuple[float, np.ndarray]:
    """Volume (m^3) and inertia per unit density (m^5) about the shape's own centre."""
    if kind == "box":
        x, y, z = size
        v = x * y * z
        return v, np.diag([y * y + z * z, x * x + z * z, x * x + y * y]) * v / 12.0
    if kind == "cylinder":
        r, length = size
        v = math.pi * r * r * length
        ixy = v * (3 * r * r + length * length) / 12.0
        return v, np.diag([ixy, ixy, v * r * r / 2.0])
    r = size[0]
    v = 4.0 / 3.0 * math.pi * r ** 3
    return v, np.eye(3) * 0.4 * v * r * r


def shapes_volume(shapes: tuple[Shape, ...] | list[Shape]) -> float:
    """Total volume (m^3) of primitive shapes, overlaps counted twice."""
    return float(sum(_shape_volume_inertia(s.kind, s.size)[0] for s in shapes))


_SHAPE_SIZES = {"box": 3, "cylinder": 2, "sphere": 1}


def check_shapes(body: BodySpec) -> None:
    """A :class:`SpecError` naming the body and the shape when a shape of ``body`` is not a primitive
    every backend builds (box, cylinder, sphere with positive finite sizes and a finite pose)."""
    for index, shape in enumerate(body.shapes):
        where = f"body '{body.name}' (kind {body.kind}), shape {index}"
        field_name = f"bodies.{body.name}.shapes[{index}]"
        if shape.kind not in _SHAPE_SIZES:
            raise SpecError("<scene>", field_name, f"{where}: backends build {', '.join(_SHAPE_SIZES)}, not '{shape.kind}'")
        size = tuple(shape.size)
        if len(size) != _SHAPE_SIZES[shape.kind] or not all(
                isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in size):
            raise SpecError("<scene>", field_name,
                            f"{where}: a {shape.kind} needs {_SHAPE_SIZES[shape.kind]} positive sizes (m), got {size}")
        T = np.asarray(shape.T_body_shape, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise SpecError("<scene>", field_name, f"{where}: T_body_shape must be a finite 4x4 transform")


def mass_properties(body: BodySpec) -> MassProperties:
    """Centre of mass and inertia of ``body`` from its colliding shapes (all shapes if none collide),
    for backends that need them explicitly. Static bodies get the identity frame."""
    shapes = [s for s in body.shapes if s.collide] or list(body.shapes)
    if body.is_static or not shapes:
        return MassProperties(0.0, np.eye(4), np.zeros(3))
    parts = [(_shape_volume_inertia(s.kind, s.size), s.T_body_shape) for s in shapes]
    total_v = sum(v for (v, _), _ in parts)
    com = sum(v * T[:3, 3] for (v, _), T in parts) / total_v
    inertia = np.zeros((3, 3))
    for (v, I_shape), T in parts:
        R, d = T[:3, :3], T[:3, 3] - com
        inertia += R @ I_shape @ R.T + v * (d @ d * np.eye(3) - np.outer(d, d))
    T_body_com = np.eye(4)
    T_body_com[:3, 3] = com
    return MassProperties(body.mass, T_body_com, np.maximum(np.diag(inertia) * body.mass / total_v, 1e-9))


class SimBackend(abc.ABC):
    """A simulated robot in a scene, stepped at ``config.control_hz`` with 21-D-style actions.

    Use as a context manager (or call :meth:`close`). Call :meth:`load_scene` before anything else;
    it can be called again to start over in another scene.
    """

    name: ClassVar[str] = "abstract"
    renderer: ClassVar[str] = ""
    """What renders :meth:`render_view` (``pybullet_tiny``, ``pybullet_mirror``, ...), for dataset
    attributes: images from different renderers differ."""
    exact_restore: ClassVar[bool] = True
    """Whether restoring a state and stepping repeats what followed its save bit for bit (PyBullet,
    whose contact caches cannot be saved, restores by re-running the calls since the load; SAPIEN
    resumes from its packed blob). A backend that cannot sets False: restoring then repeats the run
    only approximately, and :attr:`pass_repeats` must say so. Every backend restores joint and body
    states exactly."""
    save_changes_run: ClassVar[bool] = False
    """Whether a save may change the run it is taken in (SAPIEN: its save resumes from the blob it
    packed, resetting solver caches, 1.3 mm off once the fingers touch the cup). PyBullet's saves
    change nothing."""

    @property
    def pass_repeats(self) -> bool:
        """Whether the run since the last :meth:`load_scene` (its saves, restores and teleports
        undone included) is what its actions give when replayed from the scene: by default
        :attr:`exact_restore`; a backend whose undone teleports can change the run says per run
        (PyBullet: until a teleport undone moved a body, or the robot while it touched something).
        The replay audit re-runs every demo whose pass it is not."""
        return self.exact_restore

    def __init__(self, robot: RobotSpec, config: BackendConfig | None = None) -> None:
        self.robot = robot
        self.config = config or BackendConfig()
        self._scene: SceneSpec | None = None
        self.render_s = 0.0  # wall time (s) spent in render() so far

    @classmethod
    def solver_settings(cls, config: BackendConfig) -> dict[str, Any]:
        """What this backend's engine solves with under ``config``, in the engine's own terms (recorded
        with datasets as the ``solver`` attribute): a backend may map the generic
        ``solver_iterations`` to its own counts, and this says what it actually ran."""
        return {"solver_iterations": config.solver_iterations}

    # ---------------------------------------------------------------- lifecycle
    @abc.abstractmethod
    def load_scene(self, scene: SceneSpec) -> None:
        """Replace the world by ``scene``; the robot at ``scene.robot_base_xyyaw`` in keyframe
        ``scene.robot_keyframe`` with its grippers open, holding that configuration."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the simulator. Idempotent."""

    def __enter__(self) -> SimBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def scene(self) -> SceneSpec:
        if self._scene is None:
            raise MomagenError(f"{self.name} backend: no scene is loaded; call load_scene(scene) first")
        return self._scene

    @property
    def control_dt(self) -> float:
        """Duration (s) of one :meth:`step`."""
        return 1.0 / self.config.control_hz

    # ---------------------------------------------------------------- stepping
    @property
    @abc.abstractmethod
    def time_s(self) -> float:
        """Simulated time (s) since the scene was loaded."""

    @abc.abstractmethod
    def step(self, action: np.ndarray) -> None:
        """Hold ``action`` (shape ``(robot.action_dim,)``, layout ``robot.action_layout``) for one
        control step. Targets are clipped to the joint limits and approached no faster than the
        URDF velocity limits; gripper commands are clipped to [-1, 1]. A finger blocked by an
        object short of its target squeezes it with ``robot.gripper.max_force``."""

    # ---------------------------------------------------------------- state reads
    @abc.abstractmethod
    def joint_positions(self) -> np.ndarray:
        """Joint positions (m or rad), ``robot.joint_names`` order."""

    @abc.abstractmethod
    def joint_velocities(self) -> np.ndarray:
        """Joint velocities (m/s or rad/s), ``robot.joint_names`` order."""

    def base_pose(self) -> tuple[float, float, float]:
        """Base (x m, y m, yaw rad in [-pi, pi)) in the world."""
        x, y, yaw = self.joint_positions()[self.robot.group_indices("base")]
        return float(x), float(y), float((yaw + math.pi) % (2 * math.pi) - math.pi)

    @abc.abstractmethod
    def link_pose(self, link: str) -> np.ndarray:
        """``T_world_link`` of a URDF link frame of the robot."""

    @abc.abstractmethod
    def object_pose(self, name: str) -> np.ndarray:
        """``T_world_body`` of a scene body (its BodySpec frame)."""

    @property
    def object_names(self) -> tuple[str, ...]:
        """Names of the scene bodies, in scene order."""
        return self.scene.names

    @abc.abstractmethod
    def object_id(self, name: str) -> int:
        """The id of a scene body in segmentation images and ray hits."""

    @property
    @abc.abstractmethod
    def robot_id(self) -> int:
        """The robot's id in segmentation images and ray hits."""

    def gripper_width(self, side: str) -> float:
        """Jaw opening (m) of arm ``side``: the sum of its finger joint positions."""
        names = self.robot.joint_names
        q = self.joint_positions()
        return float(sum(q[names.index(j)] for j in self.arm(side).gripper_joints))

    @abc.abstractmethod
    def held_object(self, side: str) -> str | None:
        """The body held by arm ``side``: in physical mode the dynamic body touched by every finger
        link, in assisted mode the attached body; None if there is none."""

    @abc.abstractmethod
    def contacts(self, body_a: str | None = None, body_b: str | None = None) -> list[Contact]:
        """Contact points from the last physics step, optionally only those of ``body_a`` (then
        reported as body A) and/or ``body_b``. The robot is named ``robot.name``."""

    # ---------------------------------------------------------------- writes
    @abc.abstractmethod
    def set_robot_q(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        """Teleport the robot to ``q`` with joint velocities ``qd`` (same order; default zero) and
        hold it at ``q``. Assisted attachments keep their object on the palm."""

    @abc.abstractmethod
    def set_object_pose(self, name: str, T_world_body: np.ndarray) -> None:
        """Teleport a scene body (zero velocity); an assisted attachment of it is released."""

    @abc.abstractmethod
    def save_state(self) -> SimState:
        """Snapshot the simulation: joint and body states and the backend's own (targets, gripper
        commands, attachments); see :attr:`exact_restore` for what a save may change."""

    @abc.abstractmethod
    def restore_state(self, state: SimState) -> None:
        """Return to ``state``: every joint and body exactly as saved; with :attr:`exact_restore`
        the same actions then give the steps that followed its save bit for bit. States are only
        valid for the backend and scene load that saved them."""

    @contextmanager
    def state_saver(self) -> Iterator[SimState]:
        """Context manager that restores the current state on exit (for samplers that move the world)."""
        state = self.save_state()
        try:
            yield state
        finally:
            self.restore_state(state)

    @contextmanager
    def looking(self) -> Iterator[SimBackend]:
        """A world to look in: the current scene, robot and objects, in which a sampler may teleport
        (``set_robot_q``, ``set_object_pose``) and sense (``render``, ``ray_cast``, ``link_pose``)
        while this world's run stays as it is. Here: this backend inside a :meth:`state_saver`; a
        backend whose undone teleports change the run gives a separate world instead (PyBullet: a
        second client). Steps taken in it are not allowed."""
        with self.state_saver():
            yield self

    # ---------------------------------------------------------------- sensing
    def render(self, camera: str, width: int | None = None, height: int | None = None,
               window: Window | None = None) -> CameraImage:
        """Render a camera of the robot spec (default size: the spec's; ``window``: only that part of
        it, see :meth:`render_view`); the wall time is added to ``render_s``."""
        if camera not in self.robot.cameras:
            raise UnknownNameError("camera", camera, self.robot.cameras)
        cam = self.robot.cameras[camera]
        t0 = time.perf_counter()
        try:
            return self.render_view(self.link_pose(cam.frame), cam.fov_y_deg, width or cam.width,
                                    height or cam.height, cam.near, cam.far, window)
        finally:
            self.render_s += time.perf_counter() - t0

    @abc.abstractmethod
    def render_view(self, T_world_camera: np.ndarray, fov_y_deg: float, width: int, height: int,
                    near: float = 0.05, far: float = 10.0, window: Window | None = None) -> CameraImage:
        """Render from a free camera (body convention, vertical field of view in degrees, clip
        planes in m). With ``window`` = (row, column, rows, columns) only that part of the
        ``width`` x ``height`` image, pixel for pixel the same as the whole image's (``K`` shifted
        to the window's corner)."""

    @abc.abstractmethod
    def ray_cast(self, origins: np.ndarray, ends: np.ndarray) -> RayHits:
        """Cast N rays from ``origins`` (N, 3) to ``ends`` (N, 3) in the world (m)."""

    # ---------------------------------------------------------------- helpers for implementations
    def arm(self, side: str) -> ArmSpec:
        """The spec of arm ``side``, or :class:`UnknownNameError` listing the sides."""
        if side not in self.robot.arms:
            raise UnknownNameError("arm side", side, self.robot.arms)
        return self.robot.arms[side]

    def check_action(self, action: np.ndarray) -> np.ndarray:
        """``action`` as a float array of shape ``(action_dim,)`` with finite values, or :class:`ActionError`."""
        a = np.asarray(action, dtype=float)
        n = self.robot.action_dim
        if a.shape != (n,):
            layout = ", ".join(f"{g} {k}" for g, k in self.robot.action_layout)
            raise ActionError(f"action must have shape ({n},) laid out as [{layout}], got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ActionError(f"action has non-finite values at indices {np.flatnonzero(~np.isfinite(a)).tolist()}")
        return a

    def check_q(self, q: np.ndarray) -> np.ndarray:
        """``q`` as a float array of shape ``(len(joint_names),)`` with finite values, or :class:`ActionError`."""
        q = np.asarray(q, dtype=float)
        n = len(self.robot.joint_names)
        if q.shape != (n,) or not np.all(np.isfinite(q)):
            raise ActionError(f"q must be {n} finite values in robot.joint_names order, got shape {q.shape}")
        return q

    # ---------------------------------------------------------------- actions -> joint targets
    def _prepare_action_map(self) -> None:
        """Index maps from the action vector to the joint-target vector, built once (a backend
        extends it with what its own stepping needs)."""
        spec = self.robot
        self._joint_slots: list[tuple[slice, np.ndarray]] = []
        self._gripper_slots: list[tuple[int, str, np.ndarray]] = []
        slices = spec.action_slices()
        for group, _ in spec.action_layout:
            idx = spec.group_indices(group)
            if group.endswith("gripper"):
                side = next(s for s, a in spec.arms.items() if a.gripper_joints == spec.joint_groups[group])
                self._gripper_slots.append((slices[group].start, side, idx))
            else:
                self._joint_slots.append((slices[group], idx))
        self._lower, self._upper = spec.limits()
        self._wrap = np.array([spec.joints[j].kind in ("revolute", "continuous") and j in spec.joint_groups["base"]
                               for j in spec.joint_names])
        self._targets = np.zeros(len(spec.joint_names))

    def _targets_of(self, a: np.ndarray, gripping: Container[str]) -> np.ndarray:
        """The joint targets of the checked action ``a`` (the gripper commands are kept in
        ``self._gripper_cmd``): joints within their limits, the base heading the equivalent closest
        to the previous target, the fingers at their command's target, except those of a side in
        ``gripping`` that is commanded closed (an assisted grip holds its fingers where they closed)."""
        targets = self._targets.copy()
        for sl, idx in self._joint_slots:
            targets[idx] = a[sl]
        prev = self._targets[self._wrap]
        targets[self._wrap] = prev + (targets[self._wrap] - prev + math.pi) % (2 * math.pi) - math.pi
        np.clip(targets, self._lower, self._upper, out=targets)
        for i, side, idx in self._gripper_slots:
            self._gripper_cmd[side] = min(1.0, max(-1.0, float(a[i])))
            held = side in gripping and a[i] > 0.0
            targets[idx] = self._targets[idx] if held else self.finger_target(a[i])
        return targets

    def finger_target(self, command: float) -> float:
        """Per-finger joint target (m) of a gripper command in [-1, 1] (-1 open, +1 closed)."""
        g = self.robot.gripper
        c = min(1.0, max(-1.0, float(command)))
        return g.open + 0.5 * (c + 1.0) * (g.closed - g.open)

    def finger_command(self, finger_q: float) -> float:
        """Inverse of :meth:`finger_target`: the command that holds a finger at ``finger_q`` (m)."""
        g = self.robot.gripper
        span = g.closed - g.open
        return min(1.0, max(-1.0, 2.0 * (finger_q - g.open) / span - 1.0)) if span else -1.0
