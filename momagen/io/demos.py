"""Demos on disk: robomimic's HDF5 layout, written step by step from a backend and read back.

One layout serves the source demo of a task (``tasks/<name>/source_demo.hdf5``, one demo) and the
generated datasets (many), so :mod:`momagen.io.replay` and :mod:`momagen.authoring.lint` read both::

    /                                 attrs: format, task, task_path, robot, backend, renderer (what rendered
                                             its cameras, ``SimBackend.renderer``; "" if unrecorded), backend_config (JSON),
                                             solver (JSON: what the engine solved with, ``SimBackend.solver_settings``),
                                             control_hz, level, method, seed (-1: none), source_demo,
                                             config (JSON), scene (JSON: the task's default scene, every body
                                             with kind, parameters and pose), annotation (JSON: the source
                                             demo's), env_args (JSON)
    data/                             attrs: the same, plus total (number of steps over all demos)
    data/demo_<i>/                    attrs: num_samples T, annotation (JSON, "null" if none),
                                             scene (JSON: this demo's exact initial scene), object_names (JSON),
                                             joint_names (JSON), state_layout (JSON), success (-1/0/1)
        actions                       (T, 21)  the action applied at step t (robot.action_layout)
        states                        (T, K)   flat state [q | qd | pose of each object], see state_layout
        rewards, dones                (T,)     1 at the last step (reward only if the demo succeeded)
        obs/joint_pos, obs/joint_vel  (T, 23)  robot.joint_names order (m, rad; m/s, rad/s)
        obs/base_pose                 (T, 3)   x, y (m), yaw (rad) in the world
        obs/left_eef_pose, right_...  (T, 7)   eef frame in the world: position (m), quaternion xyzw
        obs/gripper_width             (T, 2)   jaw opening (m), left and right
        obs/proprio                   (T, 21)  base velocity in the base frame (vx, vy m/s, wz rad/s), torso 4,
                                               left arm 6, right arm 6, gripper widths 2
        datagen_info/eef_pose         (T, 2, 7) left, right
        datagen_info/base_pose        (T, 3)
        datagen_info/gripper_width    (T, 2)
        datagen_info/held_objects     (T, 2)   str: what each gripper holds ("" for nothing)
        datagen_info/object_poses/<n> (T, 7)   body frame of each recorded object in the world
        datagen_info/subtask_boundaries (P, 2, 3) int: per phase and arm (left, right): phase start,
                                               mp_end_step, subtask_term_step; -1 for an idle arm
        final/                        the same states, obs/ and datagen_info/ keys with 1 row: the state after
                                      the last action

Row ``t`` of ``states``, ``obs`` and ``datagen_info`` is observed *before* ``actions[t]`` is applied, as
in robomimic; ``final`` holds the state after the last one. A phase starts at the previous phase's
end step (0 for the first).

Files use the HDF5 1.8 format (``libver=("v108", "v108")``) rather than ``latest``: a ``latest`` file
whose writer is killed keeps its "open for write" flag and cannot be opened again without
``h5clear``, while a 1.8 file keeps every demo that was flushed. :class:`DemoWriter` writes each demo
under a staging name outside ``data/`` (``/.partial_demo_<i>``), moves it to ``data/demo_<i>`` only
once it is complete and flushes, so a writer killed at any moment (even ``kill -9`` mid-append)
leaves whole demos under ``data/`` and at most one staging group, which readers never see and the
next writer of the file removes. Every array carries HDF5's fletcher32 checksum: a corrupted array
is reported by :func:`load_demo` (a :class:`~momagen.errors.SpecError` naming the file and key)
instead of being read as data. The checksum covers the array's bytes; for the string arrays
(``held_objects``) that is the references to the strings, not the strings themselves.
"""

from __future__ import annotations

import json
import logging
import resource
import shutil
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from momagen.errors import SpecError
from momagen.world.assets import build_body
from momagen.world.geometry import T_to_pos_quat, make_T
from momagen.world.robot import SIDES, RobotSpec
from momagen.world.scene import SceneSpec

log = logging.getLogger(__name__)

FORMAT = "momagen-demo-1"
LIBVER = ("v108", "v108")
OBS_KEYS = ("joint_pos", "joint_vel", "base_pose", "left_eef_pose", "right_eef_pose", "gripper_width", "proprio")
NOTHING = ""


def pose7(T: np.ndarray) -> np.ndarray:
    """4x4 transform -> (7,) position (m) and quaternion xyzw."""
    pos, quat = T_to_pos_quat(np.asarray(T, float))
    return np.concatenate([pos, quat])


def T_from_pose7(p: np.ndarray) -> np.ndarray:
    return make_T(p[:3], p[3:7])


@dataclass
class Frames:
    """Robot and object states at N instants (N rows each)."""

    q: np.ndarray  # (N, n_joints)
    qd: np.ndarray  # (N, n_joints)
    base_pose: np.ndarray  # (N, 3) x, y, yaw
    eef_pose: np.ndarray  # (N, 2, 7) left, right; position + quaternion xyzw
    gripper_width: np.ndarray  # (N, 2) m
    held: list[tuple[str | None, str | None]]  # (left, right) per row
    object_poses: dict[str, np.ndarray]  # name -> (N, 7)
    proprio: np.ndarray  # (N, 21)

    def __len__(self) -> int:
        return int(self.q.shape[0])

    @classmethod
    def stack(cls, rows: Sequence[Frames]) -> Frames:
        names = list(rows[0].object_poses) if rows else []
        return cls(*(np.concatenate([getattr(r, k) for r in rows]) for k in ("q", "qd", "base_pose", "eef_pose",
                                                                               "gripper_width")),
                   held=[h for r in rows for h in r.held],
                   object_poses={n: np.concatenate([r.object_poses[n] for r in rows]) for n in names},
                   proprio=np.concatenate([r.proprio for r in rows]))

    def states(self) -> np.ndarray:
        """Flat states (N, K): q, qd, then each object's pose (see :func:`state_layout`)."""
        return np.concatenate([self.q, self.qd, *self.object_poses.values()], axis=1)


def state_layout(n_joints: int, object_names: Sequence[str]) -> list[dict[str, Any]]:
    """Where each quantity sits in a row of ``states``: key, start column, size."""
    out = [{"key": "q", "start": 0, "size": n_joints}, {"key": "qd", "start": n_joints, "size": n_joints}]
    for i, name in enumerate(object_names):
        out.append({"key": f"object_pose/{name}", "start": 2 * n_joints + 7 * i, "size": 7})
    return out


def split_state(states: np.ndarray, layout: Sequence[dict[str, Any]]) -> dict[str, np.ndarray]:
    """A row (K,) or rows (T, K) of ``states`` as ``{key: columns}`` by a :func:`state_layout`."""
    return {e["key"]: states[..., e["start"]:e["start"] + e["size"]] for e in layout}


@dataclass
class Demo:
    """One demo in memory: ``actions[t]`` applied after observing ``obs`` row t; ``final`` after the last.

    ``scene`` is the exact initial scene (:func:`scene_to_dict`); ``attrs`` the dataset metadata
    (filled by :func:`load_demo`); ``success`` None when unknown."""

    actions: np.ndarray  # (T, action_dim)
    obs: Frames
    final: Frames
    scene: dict[str, Any]
    joint_names: tuple[str, ...]
    annotation: dict[str, Any] | None = None
    success: bool | None = None
    attrs: dict[str, Any] = field(default_factory=dict)
    name: str = "demo_0"
    path: Path | None = None

    @property
    def num_steps(self) -> int:
        return int(self.actions.shape[0])

    @property
    def object_names(self) -> tuple[str, ...]:
        return tuple(self.obs.object_poses)

    def initial_object_poses(self) -> dict[str, np.ndarray]:
        """Exact initial ``T_world_body`` of every scene body, as loaded into the simulator."""
        return {b["name"]: np.array(b["T_world_body"], float) for b in self.scene["bodies"]}

    def held_at(self, step: int) -> tuple[str | None, str | None]:
        """What the (left, right) grippers hold before action ``step`` (``num_steps``: after the last)."""
        return self.final.held[0] if step == self.num_steps else self.obs.held[step]


# ------------------------------------------------------------------ scenes and annotations as JSON

def scene_to_dict(scene: SceneSpec) -> dict[str, Any]:
    """A scene as JSON-able data that rebuilds it exactly (poses as 4x4 lists, full parameters)."""
    return {"robot_start": {"base": list(scene.robot_base_xyyaw), "keyframe": scene.robot_keyframe},
            "bodies": [{"name": b.name, "kind": b.kind, "params": _jsonable(b.params),
                        "T_world_body": np.asarray(b.T_world_body, float).tolist()} for b in scene.bodies]}


def scene_from_data(data: dict[str, Any], where: str = "<demo scene>") -> SceneSpec:
    """Inverse of :func:`scene_to_dict`; kinds and parameters are checked like a scene file's."""
    try:
        bodies = tuple(build_body(b["name"], b["kind"], np.array(b["T_world_body"], float), b["params"], file=where,
                                  field_name=f"bodies[{i}]") for i, b in enumerate(data["bodies"]))
        start = data["robot_start"]
        base = tuple(float(v) for v in start["base"])
        return SceneSpec(bodies, base, str(start["keyframe"]))  # type: ignore[arg-type]
    except (KeyError, TypeError, ValueError) as exc:
        raise SpecError(where, "scene", f"is not a scene description ({exc!r})") from None


def annotation_from_phases(phases: Sequence[Any]) -> dict[str, Any]:
    """The annotation of :class:`momagen.taskspec.task.Phase` objects in the ``task.yaml`` schema."""
    out = []
    for ph in phases:
        entry: dict[str, Any] = {"type": ph.type}
        for side in SIDES:
            a = ph.arms.get(side)
            entry[side] = None if a is None else {
                "object_ref": a.object_ref, "attached_obj": a.attached_obj, "mp_end_step": a.mp_end_step,
                "subtask_term_step": a.subtask_term_step, "retract_type": a.retract_type,
                "symmetric_object": a.symmetric_object}
        out.append(entry)
    return {"phases": out}


def subtask_boundaries(annotation: dict[str, Any]) -> np.ndarray:
    """(P, 2, 3) int: per phase and arm (left, right) the phase start, mp_end_step and
    subtask_term_step; -1 for an idle arm. A phase starts at the previous one's end."""
    phases = annotation["phases"]
    out = np.full((len(phases), len(SIDES), 3), -1, dtype=np.int64)
    start = 0
    for i, ph in enumerate(phases):
        ends = []
        for j, side in enumerate(SIDES):
            a = ph.get(side)
            if a is not None:
                out[i, j] = (start, a["mp_end_step"], a["subtask_term_step"])
                ends.append(a["subtask_term_step"])
        start = max(ends, default=start)
    return out


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


# ------------------------------------------------------------------ recording from a backend

class StepRecorder:
    """Records a run of ``backend`` step by step into a :class:`Demo`.

    Create it right after ``load_scene`` (it snapshots the scene spec as the initial scene). Each
    :meth:`record` observes the state, then applies the action (robomimic's convention: a row
    holds the observation the action was chosen from); :meth:`finish` adds the final state.
    ``object_names`` defaults to every movable body of the scene."""

    def __init__(self, backend: Any, spec: RobotSpec | None = None, object_names: Sequence[str] | None = None) -> None:
        if spec is not None and spec.name != backend.robot.name:
            raise ValueError(f"spec '{spec.name}' is not the backend's robot '{backend.robot.name}'")
        self.backend = backend
        self.spec: RobotSpec = backend.robot
        scene = backend.scene
        self.object_names = tuple(object_names) if object_names is not None else tuple(
            b.name for b in scene.bodies if not b.is_static)
        if backend.time_s > 0.0:
            log.warning("recording starts %.3f s after load_scene: a replay from the scene spec will not match",
                        backend.time_s)
        self.scene = scene_to_dict(scene)
        sl = self.spec.group_indices
        self._base, self._torso = sl("base"), sl("torso")
        self._arms = np.concatenate([sl("left_arm"), sl("right_arm")])
        self._rows: list[Frames] = []
        self._actions: list[np.ndarray] = []

    def __len__(self) -> int:
        return len(self._actions)

    def truncate(self, steps: int) -> None:
        """Forget everything recorded after the first ``steps`` steps (the search backed up)."""
        del self._rows[steps:]
        del self._actions[steps:]

    def observe(self) -> Frames:
        """The current state as one row."""
        b, spec = self.backend, self.spec
        q, qd = b.joint_positions(), b.joint_velocities()
        x, y, yaw = b.base_pose()
        widths = np.array([b.gripper_width(s) for s in SIDES])
        c, s = np.cos(yaw), np.sin(yaw)
        vx, vy, wz = qd[self._base]
        v_base = [c * vx + s * vy, -s * vx + c * vy, wz]
        proprio = np.concatenate([v_base, q[self._torso], q[self._arms], widths])
        return Frames(q=q[None], qd=qd[None], base_pose=np.array([[x, y, yaw]]),
                      eef_pose=np.stack([pose7(b.link_pose(spec.arms[s].eef_frame)) for s in SIDES])[None],
                      gripper_width=widths[None], held=[tuple(b.held_object(s) for s in SIDES)],  # type: ignore[list-item]
                      object_poses={n: pose7(b.object_pose(n))[None] for n in self.object_names},
                      proprio=proprio[None])

    def record(self, action: np.ndarray) -> None:
        """Observe, then apply ``action`` for one control step."""
        row = self.observe()
        self.backend.step(action)
        self._rows.append(row)
        self._actions.append(np.asarray(action, float).copy())

    def finish(self, annotation: dict[str, Any] | None = None, success: bool | None = None) -> Demo:
        """The recorded demo, with the state after the last action as ``final``."""
        if not self._actions:
            raise ValueError("nothing was recorded")
        return Demo(actions=np.stack(self._actions), obs=Frames.stack(self._rows), final=self.observe(),
                    scene=self.scene, joint_names=self.spec.joint_names, annotation=annotation, success=success)


# ------------------------------------------------------------------ writing

@dataclass(frozen=True)
class DatasetInfo:
    """Metadata stored with every file, so that any demo can be replayed and regenerated."""

    task: str
    robot: str
    backend: str
    backend_config: dict[str, Any]
    control_hz: float
    task_path: str = ""
    level: str = "source"  # D0, D1, D2 for generated data
    method: str = "source"  # how the demos were made: scripted, teleop, momagen, ...
    seed: int = -1  # -1: none
    source_demo: str = ""  # the source demo a generated dataset came from
    config: dict[str, Any] = field(default_factory=dict)  # the generation config
    scene: dict[str, Any] = field(default_factory=dict)  # the task's default scene (scene_to_dict)
    annotation: dict[str, Any] | None = None  # the source demo's annotation (annotation_from_phases)
    renderer: str = ""  # what rendered the backend's cameras (SimBackend.renderer); images differ between renderers
    solver: dict[str, Any] = field(default_factory=dict)
    """What the engine solved with (``SimBackend.solver_settings`` of ``backend_config``: a backend may
    map the generic ``solver_iterations`` to its own counts); empty if unrecorded."""

    def for_backend(self, backend: Any) -> DatasetInfo:
        """This info naming the backend ``backend`` (a :class:`~momagen.sim_backends.SimBackend`), the
        renderer it uses and what its solver runs with."""
        return replace(self, backend=backend.name, renderer=str(backend.renderer),
                       solver=backend.solver_settings(backend.config))

    def env_args(self) -> dict[str, Any]:
        """robomimic's ``env_args``: what is needed to rebuild the environment."""
        return {"env_name": self.task, "type": "momagen", "env_version": FORMAT,
                "env_kwargs": {"task": self.task, "task_path": self.task_path, "robot": self.robot,
                               "backend": self.backend, "backend_config": self.backend_config,
                               "control_hz": self.control_hz}}

    def attrs(self) -> dict[str, Any]:
        return {"format": FORMAT, "task": self.task, "task_path": self.task_path, "robot": self.robot,
                "backend": self.backend, "renderer": self.renderer, "grasp_mode": str(self.backend_config.get("grasp_mode", "")),
                "backend_config": json.dumps(_jsonable(self.backend_config)), "solver": json.dumps(_jsonable(self.solver)),
                "control_hz": float(self.control_hz), "level": self.level, "method": self.method,
                "seed": int(self.seed), "source_demo": self.source_demo, "config": json.dumps(_jsonable(self.config)),
                "scene": json.dumps(self.scene), "annotation": json.dumps(self.annotation),
                "env_args": json.dumps(_jsonable(self.env_args()))}


def put(g: h5py.Group, name: str, data: Any) -> h5py.Dataset:
    """``g[name] = data`` with a fletcher32 checksum (every numeric array of a demo file is written so)."""
    return g.create_dataset(name, data=data, fletcher32=True)


def _strings_crc(values: np.ndarray) -> int:
    return zlib.crc32(json.dumps([_attr_value(v) for v in np.asarray(values).ravel()]).encode())


def put_strings(g: h5py.Group, name: str, values: np.ndarray) -> h5py.Dataset:
    """A variable-length string array, which HDF5 filters cannot checksum: its CRC-32 (of the values
    as a JSON list) goes to the dataset's ``crc32`` attribute instead, checked by :func:`read_array`."""
    ds = g.create_dataset(name, data=values, dtype=h5py.string_dtype())
    ds.attrs["crc32"] = _strings_crc(values)
    return ds


def _write_frames(g: h5py.Group, frames: Frames) -> None:
    put(g, "states", frames.states())
    obs = g.create_group("obs")
    for key, value in (("joint_pos", frames.q), ("joint_vel", frames.qd), ("base_pose", frames.base_pose),
                       ("left_eef_pose", frames.eef_pose[:, 0]), ("right_eef_pose", frames.eef_pose[:, 1]),
                       ("gripper_width", frames.gripper_width), ("proprio", frames.proprio)):
        put(obs, key, value)
    info = g.create_group("datagen_info")
    for key, value in (("eef_pose", frames.eef_pose), ("base_pose", frames.base_pose),
                       ("gripper_width", frames.gripper_width)):
        put(info, key, value)
    held = np.array([[h or NOTHING for h in row] for row in frames.held], dtype=object).reshape(len(frames), len(SIDES))
    put_strings(info, "held_objects", held)
    poses = info.create_group("object_poses")
    for name, p in frames.object_poses.items():
        put(poses, name, p)


def write_demo(group: h5py.Group, demo: Demo) -> None:
    """Write ``demo`` into an empty group (``data/demo_<i>``)."""
    T = demo.num_steps
    if len(demo.obs) != T or len(demo.final) != 1:
        raise ValueError(f"demo has {T} actions, {len(demo.obs)} observations and {len(demo.final)} final rows")
    group.attrs["num_samples"] = T
    group.attrs["annotation"] = json.dumps(demo.annotation)
    group.attrs["scene"] = json.dumps(demo.scene)
    group.attrs["object_names"] = json.dumps(list(demo.object_names))
    group.attrs["joint_names"] = json.dumps(list(demo.joint_names))
    group.attrs["state_layout"] = json.dumps(state_layout(len(demo.joint_names), demo.object_names))
    group.attrs["success"] = -1 if demo.success is None else int(demo.success)
    put(group, "actions", np.asarray(demo.actions, float))
    dones = np.zeros(T)
    dones[-1] = 1.0
    put(group, "dones", dones)
    put(group, "rewards", dones * float(bool(demo.success)))
    _write_frames(group, demo.obs)
    _write_frames(group.create_group("final"), demo.final)
    if demo.annotation is not None:
        put(group["datagen_info"], "subtask_boundaries", subtask_boundaries(demo.annotation))


STAGING_PREFIX = ".partial_"  # a demo being written: /.partial_demo_<i>, outside data/
SPACE_FACTOR, SPACE_MARGIN = 1.5, 1 << 20  # bytes a demo needs on disk: its arrays' x 1.5, + 1 MiB


class NoSpaceError(SpecError):
    """Not enough room left for the next demo (the disk, or the process's file-size limit)."""


def demo_nbytes(demo: Demo) -> int:
    """The bytes of a demo's arrays (states, obs and datagen_info are written for its rows and ``final``)."""
    per_frames = sum(int(np.asarray(getattr(f, k)).nbytes) for f in (demo.obs, demo.final)
                     for k in ("q", "qd", "base_pose", "eef_pose", "gripper_width", "proprio"))
    poses = sum(int(p.nbytes) for f in (demo.obs, demo.final) for p in f.object_poses.values())
    return int(np.asarray(demo.actions).nbytes) * 3 + 2 * per_frames + 3 * poses


def check_space(path: Path, nbytes: int) -> None:
    """Refuse, before writing, a demo of ``nbytes`` that would not fit: HDF5 does not survive writes
    that fail half-way (its cache is left inconsistent and h5py 3.16 can crash), so a full disk is
    reported here, with the file still at its last flush."""
    need = int(nbytes * SPACE_FACTOR) + SPACE_MARGIN
    room = shutil.disk_usage(path.parent).free
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit != resource.RLIM_INFINITY:
        room = min(room, limit - (path.stat().st_size if path.exists() else 0))
    if need > room:
        raise NoSpaceError(path, None, f"no space for another demo: it needs about {need / 1e6:.1f} MB and "
                                       f"{max(room, 0) / 1e6:.1f} MB are left (on the disk or under the process's "
                                       f"file-size limit); the demos before it are kept")


def demo_index(name: str) -> int | None:
    """``i`` of a group name ``demo_<i>``, else None."""
    return int(name[5:]) if name.startswith("demo_") and name[5:].isdigit() else None


def copy_without_staging(path: Path) -> None:
    """Rewrite ``path`` without the half-written demo a killed writer left (h5py cannot unlink a group
    whose metadata the kill left past the end of the file: "len not positive after adjustment for
    EOA"): every other object is copied into a new file that then replaces it, so the whole demos
    of ``data/`` are kept as they were."""
    tmp = path.with_name(path.name + ".rebuilt")
    with h5py.File(path, "r") as src, h5py.File(tmp, "w", libver=LIBVER) as dst:
        for key, value in src.attrs.items():
            dst.attrs[key] = value
        for name in src:
            if not name.startswith(STAGING_PREFIX):
                src.copy(src[name], dst, name=name)
    tmp.replace(path)


class DemoWriter:
    """Appends demos to ``path`` as ``data/demo_<i>``, each written completely, then moved into
    ``data/`` and flushed (see the module docstring: a kill at any moment leaves whole demos only).

    ``mode`` "w" replaces the file, "a" continues numbering after its demos (and removes a demo
    left half-written by a killed writer)."""

    def __init__(self, path: str | Path, info: DatasetInfo, mode: str = "w") -> None:
        if mode not in ("w", "a"):
            raise ValueError(f"mode must be 'w' or 'a', got {mode!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.file = h5py.File(self.path, mode, libver=LIBVER)
        staged = [k for k in self.file if k.startswith(STAGING_PREFIX)]
        if staged:
            log.info("%s: removing %s, a demo a killed writer left half-written", self.path, ", ".join(staged))
            try:
                for name in staged:
                    del self.file[name]
            except (KeyError, OSError):  # killed before its flush: its links point past the file's end
                self.file.close()
                copy_without_staging(self.path)
                self.file = h5py.File(self.path, "a", libver=LIBVER)
        data = self.file.require_group("data")
        for key, value in info.attrs().items():
            self.file.attrs[key] = value
            data.attrs[key] = value
        self._recount()

    def _recount(self) -> None:
        data = self.file["data"]
        self._next = 1 + max((i for k in data if (i := demo_index(k)) is not None), default=-1)
        data.attrs["total"] = int(sum(data[k].attrs["num_samples"] for k in data if demo_index(k) is not None))
        self.file.flush()

    @property
    def num_demos(self) -> int:
        """Demos in the file (they are numbered 0 .. num_demos - 1)."""
        return self._next

    def truncate(self, num_demos: int) -> None:
        """Remove every demo from ``demo_<num_demos>`` on (a resumed run drops the demos of attempts it
        did not record as finished, and makes them again)."""
        data = self.file["data"]
        for name in [k for k in data if (i := demo_index(k)) is not None and i >= num_demos]:
            del data[name]
        self._recount()

    def append(self, demo: Demo, attrs: dict[str, Any] | None = None,
               fill: Callable[[h5py.Group, str], None] | None = None) -> str:
        """Write one demo (with extra group ``attrs``, e.g. why a kept failed attempt failed), let
        ``fill(group, name)`` add to its group (rendered observations), then put it in place as
        ``data/demo_<i>`` and flush; returns that name. If anything fails or is interrupted before
        that, the demo is removed again and the error re-raised."""
        name = f"demo_{self._next}"
        staging = f"{STAGING_PREFIX}{name}"
        data = self.file["data"]
        check_space(self.path, demo_nbytes(demo))
        try:
            group = self.file.create_group(staging)
            write_demo(group, demo)
            for key, value in (attrs or {}).items():
                group.attrs[key] = value
            if fill is not None:
                fill(group, name)
            self.file.flush()  # the arrays first: the move below is then the only change left
            self.file.move(staging, f"data/{name}")
            data.attrs["total"] = int(data.attrs["total"]) + demo.num_steps
            self.file.flush()
        except OSError:
            raise  # the file cannot be written (full disk): touching it again only fails again
        except BaseException:
            if self.file.id.valid and staging in self.file:
                del self.file[staging]
                self.file.flush()
            raise
        self._next += 1
        return name

    def close(self) -> None:
        if self.file.id.valid:
            self.file.close()

    def __enter__(self) -> DemoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ------------------------------------------------------------------ reading

def _open(path: Path) -> h5py.File:
    if path.is_dir():
        raise SpecError(path, None, "is a folder, expected a demo file (HDF5)")
    if not path.is_file():
        raise SpecError(path, None, "demo file does not exist")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise SpecError(path, None, f"is not a readable HDF5 file ({exc})") from None


def _demo_keys(f: h5py.File, path: Path) -> list[str]:
    if "data" not in f or not isinstance(f["data"], h5py.Group):
        raise SpecError(path, "data", "is missing: not a robomimic-style demo file (expected data/demo_<i>)")
    keys = [k for k in f["data"] if k.startswith("demo_") and k[5:].isdigit()]
    return sorted(keys, key=lambda k: int(k[5:]))


def list_demos(path: str | Path) -> list[str]:
    """Names of the demos in a file (``demo_0``, ``demo_1``, ...) in index order."""
    path = Path(path)
    with _open(path) as f:
        return _demo_keys(f, path)


def _attr_value(v: Any) -> Any:
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, np.generic):
        v = v.item()
    return v


JSON_ATTRS = ("backend_config", "solver", "config", "scene", "env_args", "annotation", "object_names", "joint_names",
              "state_layout")


def read_attrs(attrs: h5py.AttributeManager, file: str | Path | None = None) -> dict[str, Any]:
    """HDF5 attributes as Python values; JSON strings are decoded (one that is not JSON is a
    :class:`SpecError` naming ``file`` and the attribute)."""
    out = {}
    for k, v in attrs.items():
        v = _attr_value(v)
        if k in JSON_ATTRS and isinstance(v, str):
            try:
                v = json.loads(v)
            except ValueError as exc:
                owner = h5py.h5i.get_name(attrs._id).decode().lstrip("/")
                raise SpecError(file or h5py.h5f.get_name(attrs._id).decode(), f"{owner}.attrs.{k}".lstrip("."),
                                f"is not JSON ({exc})") from None
        out[k] = v
    return out


def read_array(ds: h5py.Dataset, path: str | Path) -> np.ndarray:
    """All of ``ds``; an array whose checksum does not match (or that HDF5 cannot read) is a
    :class:`SpecError` naming the file and key."""
    try:
        values = np.asarray(ds[()])
    except OSError as exc:
        raise SpecError(path, ds.name.lstrip("/"), f"cannot be read, the file is corrupt: its checksum does not "
                                                    f"match or its storage is damaged ({exc})") from None
    if "crc32" in ds.attrs and _strings_crc(values) != int(ds.attrs["crc32"]):
        raise SpecError(path, ds.name.lstrip("/"), "is corrupt: its values do not match their CRC-32 (attribute crc32)")
    return values


def _read_frames(g: h5py.Group, object_names: Sequence[str], where: str, path: Path) -> Frames:
    def get(key: str) -> np.ndarray:
        if key not in g:
            raise KeyError(f"{where}/{key}")
        return read_array(g[key], path)

    held_raw = get("datagen_info/held_objects")
    held = [tuple((_attr_value(h) or None) for h in row) for row in held_raw]
    return Frames(q=get("obs/joint_pos"), qd=get("obs/joint_vel"), base_pose=get("obs/base_pose"),
                  eef_pose=get("datagen_info/eef_pose"), gripper_width=get("obs/gripper_width"),
                  held=held, object_poses={n: get(f"datagen_info/object_poses/{n}") for n in object_names},  # type: ignore[misc]
                  proprio=get("obs/proprio"))


def load_demo(path: str | Path, index: int = 0) -> Demo:
    """Read ``data/demo_<index>`` of ``path``; layout problems are :class:`SpecError` naming the key."""
    path = Path(path)
    with _open(path) as f:
        keys = _demo_keys(f, path)
        name = f"demo_{index}"
        if name not in keys:
            raise SpecError(path, f"data/{name}", f"no such demo; the file has {', '.join(keys) or 'no demos'}")
        g = f["data"][name]
        where = f"data/{name}"
        try:
            attrs = read_attrs(g.attrs, path)
            object_names = attrs["object_names"]
            obs = _read_frames(g, object_names, where, path)
            if "final" not in g:
                raise KeyError(f"{where}/final")
            final = _read_frames(g["final"], object_names, f"{where}/final", path)
            if "actions" not in g:
                raise KeyError(f"{where}/actions")
            actions = np.asarray(read_array(g["actions"], path), float)
            for key in ("dones", "rewards", "states", "datagen_info/subtask_boundaries"):
                if key in g:
                    read_array(g[key], path)  # checked, so that a corrupt demo is never taken for a good one
            demo = Demo(actions=actions, obs=obs, final=final, scene=attrs["scene"],
                        joint_names=tuple(attrs["joint_names"]), annotation=attrs.get("annotation"),
                        success=None if attrs.get("success", -1) < 0 else bool(attrs["success"]),
                        attrs=read_attrs(f["data"].attrs, path), name=name, path=path)
        except KeyError as exc:
            missing = str(exc.args[0]) if exc.args else "?"
            raise SpecError(path, missing if missing.startswith("data/") else f"{where}.attrs.{missing}",
                            "is missing: not a momagen demo file (see momagen.io.demos)") from None
    T = demo.num_steps
    arrays = {"obs/joint_pos": obs.q, "obs/base_pose": obs.base_pose, "datagen_info/eef_pose": obs.eef_pose,
              **{f"datagen_info/object_poses/{n}": p for n, p in obs.object_poses.items()}}
    for key, arr in arrays.items():
        if arr.shape[0] != T:
            raise SpecError(path, f"{where}/{key}", f"has {arr.shape[0]} rows but the demo has {T} actions")
    if len(obs.held) != T or len(final) != 1:
        raise SpecError(path, f"{where}/datagen_info/held_objects", f"has {len(obs.held)} rows, expected {T}")
    return demo
