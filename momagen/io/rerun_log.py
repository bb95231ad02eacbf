"""Rerun recordings: the scene, the robot and camera images on timelines, saved to one ``.rrd``.

Entity layout (open the file with ``rerun FILE.rrd``)::

    world/bodies/<name>          every scene body: shapes logged once, pose on the timeline
    world/robot/<link>           every robot link: shapes once, pose on the timeline
    world/robot/cameras/<name>   camera pinhole + rgb / depth / segmentation images
    <anything>/log               text events (search nodes, failures, ...)

A search recording has one tab per attempt in its blueprint (:meth:`Recorder.add_attempt_view`) and
a ``search`` timeline that counts nodes over the whole recording (:meth:`Recorder.tick`). An attempt
logs into a :class:`RecordingBuffer` wherever it runs (this process, a local worker, a Ray actor);
the writing process replays the buffers into its one :class:`Recorder` in attempt order, so the
recording is the same whatever the executor and the number of workers.

Shapes are logged once as static data under ``.../shapes`` and moved by a ``Transform3D`` on the
entity itself, so a long recording stays small. The library never prints: a recorder is passed
in by whoever wants one, and code that gets ``None`` logs nothing.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Protocol

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from momagen.world.bodies import Shape
from momagen.world.geometry import matrix_to_quat
from momagen.world.robot import RobotSpec, read_urdf_shapes
from momagen.world.scene import SceneSpec


class CameraFrame(Protocol):
    """What :meth:`Recorder.log_camera` needs of a rendered image (see ``sim_backends.base``)."""

    rgb: np.ndarray
    depth_m: np.ndarray
    segmentation: np.ndarray
    K: np.ndarray
    T_world_camera: np.ndarray


def _transform(T: np.ndarray) -> rr.Transform3D:
    return rr.Transform3D(translation=T[:3, 3], rotation=rr.Quaternion(xyzw=matrix_to_quat(T[:3, :3])))


def shaped_links(shapes: Mapping[str, list[Shape]]) -> tuple[str, ...]:
    """The links of ``read_urdf_shapes`` that have shapes, i.e. whose poses are worth logging."""
    return tuple(link for link, s in shapes.items() if s)


def _rgba8(rgba: Iterable[float]) -> list[int]:
    return [int(round(255 * max(0.0, min(1.0, c)))) for c in rgba]


class Recorder:
    """A rerun recording stream saved to ``path``; timelines are set with :meth:`set_time`."""

    def __init__(self, path: str | Path, app_id: str = "momagen") -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(app_id)
        self.rec.save(str(self.path))
        self._robot_links: tuple[str, ...] = ()
        self._ticks: dict[str, int] = {}
        self._views: list[rrb.Container | rrb.View] = []
        self._active: int | None = None

    def set_time(self, timeline: str, step: int) -> None:
        self.rec.set_time(timeline, sequence=int(step))

    def tick(self, timeline: str = "search") -> int:
        """Advance ``timeline`` by one over the whole recording (never restarting) and set it; returns
        the new time. A search logs each node at its own tick, so attempts follow each other in time."""
        self._ticks[timeline] = self._ticks.get(timeline, 0) + 1
        self.set_time(timeline, self._ticks[timeline])
        return self._ticks[timeline]

    def add_attempt_view(self, root: str, title: str, look_target: np.ndarray, eye: np.ndarray, failed: bool = False) -> None:
        """A blueprint tab for one attempt (sent with the recording on :meth:`close`): a 3-D view of
        ``root`` (its scene and robot) seen from ``eye`` towards ``look_target``, the attempt's
        summary document and its WARN/ERROR log lines. The first failed attempt's tab opens first."""
        if failed and self._active is None:
            self._active = len(self._views)
        self._views.append(rrb.Horizontal(
            rrb.Spatial3DView(origin="/", contents=[f"+ /{root}/**", f"- /{root}/summary"],
                              name=f"{title}: 3-D",
                              eye_controls=rrb.EyeControls3D(position=[float(v) for v in eye],
                                                             look_target=[float(v) for v in look_target])),
            rrb.Vertical(
                rrb.TextDocumentView(origin=f"/{root}/summary", name="summary"),
                rrb.TextLogView(origin=f"/{root}", contents=[f"+ /{root}/**", f"- /{root}/failures"], name="warnings and errors",
                                rows=rrb.archetypes.TextLogRows(filter_by_log_level=["WARN", "ERROR"])),
                row_shares=[1, 2]),
            column_shares=[3, 2], name=title))

    def log_shapes(self, entity: str, shapes: Iterable[Shape]) -> None:
        """Log primitives (in the entity's frame) once, as static data."""
        by_kind: dict[str, list[Shape]] = {"box": [], "cylinder": [], "sphere": []}
        for s in shapes:
            by_kind[s.kind].append(s)
        solid = rr.components.FillMode.Solid
        if boxes := by_kind["box"]:
            self.rec.log(f"{entity}/shapes/boxes", rr.Boxes3D(
                half_sizes=[np.array(s.size) / 2 for s in boxes], centers=[s.T_body_shape[:3, 3] for s in boxes],
                quaternions=[rr.Quaternion(xyzw=matrix_to_quat(s.T_body_shape[:3, :3])) for s in boxes],
                colors=[_rgba8(s.rgba) for s in boxes], fill_mode=solid), static=True)
        if cyls := by_kind["cylinder"]:
            self.rec.log(f"{entity}/shapes/cylinders", rr.Cylinders3D(
                lengths=[s.size[1] for s in cyls], radii=[s.size[0] for s in cyls],
                centers=[s.T_body_shape[:3, 3] for s in cyls],
                quaternions=[rr.Quaternion(xyzw=matrix_to_quat(s.T_body_shape[:3, :3])) for s in cyls],
                colors=[_rgba8(s.rgba) for s in cyls], fill_mode=solid), static=True)
        if spheres := by_kind["sphere"]:
            self.rec.log(f"{entity}/shapes/spheres", rr.Ellipsoids3D(
                half_sizes=[[s.size[0]] * 3 for s in spheres], centers=[s.T_body_shape[:3, 3] for s in spheres],
                colors=[_rgba8(s.rgba) for s in spheres], fill_mode=solid), static=True)

    def log_scene(self, scene: SceneSpec, root: str = "world/bodies") -> None:
        """Every body's shapes (static) and its initial pose."""
        for body in scene.bodies:
            self.log_shapes(f"{root}/{body.name}", body.shapes)
            self.rec.log(f"{root}/{body.name}", _transform(body.T_world_body), static=body.is_static)

    def log_robot_model(self, spec: RobotSpec, root: str = "world/robot") -> None:
        """The robot's visual shapes per link, static; poses come with :meth:`log_link_poses`."""
        shapes = read_urdf_shapes(spec.urdf_path, "visual")
        self._robot_links = shaped_links(shapes)
        for link in self._robot_links:
            self.log_shapes(f"{root}/{link}", shapes[link])

    @property
    def robot_links(self) -> tuple[str, ...]:
        """Links that have shapes, i.e. whose poses are worth logging."""
        return self._robot_links

    def log_link_poses(self, T_world_link: Mapping[str, np.ndarray], root: str = "world/robot") -> None:
        for link, T in T_world_link.items():
            self.rec.log(f"{root}/{link}", _transform(T))

    def log_body_poses(self, T_world_body: Mapping[str, np.ndarray], root: str = "world/bodies") -> None:
        for name, T in T_world_body.items():
            self.rec.log(f"{root}/{name}", _transform(T))

    def log_camera(self, entity: str, frame: CameraFrame, depth_far_m: float = 10.0) -> None:
        """A camera pinhole at its pose (body convention: forward-left-up) with its three images."""
        h, w = frame.depth_m.shape
        self.rec.log(entity, _transform(frame.T_world_camera))
        self.rec.log(entity, rr.Pinhole(image_from_camera=frame.K, width=w, height=h,
                                        camera_xyz=rr.ViewCoordinates.FLU, image_plane_distance=0.3))
        self.rec.log(f"{entity}/rgb", rr.Image(frame.rgb))
        depth = np.where(frame.depth_m < depth_far_m, frame.depth_m, 0.0).astype(np.float32)
        self.rec.log(f"{entity}/depth", rr.DepthImage(depth, meter=1.0))
        self.rec.log(f"{entity}/segmentation", rr.SegmentationImage(np.maximum(frame.segmentation, 0).astype(np.uint16)))

    def log_path(self, entity: str, points_xyz: np.ndarray, color: Iterable[float] = (0.1, 0.6, 1.0, 1.0)) -> None:
        self.rec.log(entity, rr.LineStrips3D([np.asarray(points_xyz)], colors=[_rgba8(color)], radii=0.01))

    def log_points(self, entity: str, points_xyz: np.ndarray, colors: np.ndarray | None = None,
                   radius: float = 0.02, labels: list[str] | None = None) -> None:
        self.rec.log(entity, rr.Points3D(np.asarray(points_xyz), colors=colors, radii=radius, labels=labels))

    def log_text(self, entity: str, text: str, level: str = "INFO") -> None:
        self.rec.log(entity, rr.TextLog(text, level=level))

    def log_document(self, entity: str, markdown: str) -> None:
        self.rec.log(entity, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN))

    def log_boxes(self, entity: str, T_world_box: list[np.ndarray], half_sizes: list[np.ndarray],
                  color: Iterable[float] = (1.0, 0.1, 0.1, 1.0), labels: list[str] | None = None) -> None:
        """Wire-frame boxes, each at its pose ``T_world_box`` (4x4) with ``half_sizes`` (3,) in m."""
        self.rec.log(entity, rr.Boxes3D(half_sizes=half_sizes, centers=[T[:3, 3] for T in T_world_box],
                                        quaternions=[rr.Quaternion(xyzw=matrix_to_quat(T[:3, :3])) for T in T_world_box],
                                        colors=[_rgba8(color)] * len(T_world_box), labels=labels, radii=0.01,
                                        fill_mode=rr.components.FillMode.MajorWireframe))

    def clear(self, entity: str) -> None:
        """Nothing at ``entity`` (and below) from the current time on."""
        self.rec.log(entity, rr.Clear(recursive=True))

    def log_scalar(self, entity: str, value: float) -> None:
        self.rec.log(entity, rr.Scalars(float(value)))

    def close(self) -> None:
        if self._views:
            self.rec.send_blueprint(rrb.Blueprint(rrb.Tabs(*self._views, active_tab=self._active),
                                                  rrb.TimePanel(timeline="search", state="expanded"),
                                                  rrb.BlueprintPanel(state="collapsed"),
                                                  rrb.SelectionPanel(state="collapsed")))
        self.rec.flush()
        self.rec.disconnect()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RecordingBuffer:
    """One attempt's :class:`Recorder` calls, kept in order to be replayed into the run's recorder.

    It has the recorder's logging methods and records each call with its arguments (arrays, specs:
    plain picklable data), so an attempt can log in a worker process and the buffer travel back with
    its outcome. ``tick`` counts this buffer's own ticks; on :meth:`replay` the recorder's ``tick``
    places them after everything replayed before, so attempts follow each other on the timeline.
    """

    LOGGING = frozenset({"set_time", "add_attempt_view", "log_shapes", "log_scene", "log_link_poses",
                         "log_body_poses", "log_camera", "log_path", "log_points", "log_text",
                         "log_document", "log_boxes", "clear", "log_scalar"})

    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple, dict]] = []
        self._robot_links: tuple[str, ...] = ()
        self._ticks = 0

    def __getattr__(self, name: str):  # only the logging methods; everything else is a real AttributeError
        if name not in RecordingBuffer.LOGGING:
            raise AttributeError(name)

        def call(*args: object, **kwargs: object) -> None:
            self.calls.append((name, args, kwargs))
        return call

    def tick(self, timeline: str = "search") -> int:
        self.calls.append(("tick", (timeline,), {}))
        self._ticks += 1
        return self._ticks

    def log_robot_model(self, spec: RobotSpec, root: str = "world/robot") -> None:
        self.calls.append(("log_robot_model", (spec,), {"root": root}))
        self._robot_links = shaped_links(read_urdf_shapes(spec.urdf_path, "visual"))

    @property
    def robot_links(self) -> tuple[str, ...]:
        return self._robot_links

    def replay(self, recorder: Recorder) -> None:
        """Make every recorded call on ``recorder``, in order."""
        for name, args, kwargs in self.calls:
            getattr(recorder, name)(*args, **kwargs)
