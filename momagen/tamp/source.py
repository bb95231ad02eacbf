"""The annotated source demo cut into per-phase, per-arm contact segments, and their transfer to a new scene.

Each active arm of a phase has a free-space part (phase start to ``mp_end_step``, re-planned, so
only its last pose, the pregrasp, is kept) and a contact part (``mp_end_step`` to
``subtask_term_step``, replayed in task space). The contact part is stored in the frame of the
arm's reference ``ref``: the object ``object_ref``, or the robot base frame when ``object_ref``
is ``'robot'`` (coordinated phases, where both arms share that frame so their relative motion is
kept)::

    T_ref_eef[k] = inv(T_world_ref_src) @ T_world_eef_src[mp_end_step + k],   k = 0 .. K-1

with ``T_world_ref_src`` the reference's pose at ``mp_end_step`` (an object moved by the contact
itself, e.g. a cup being lifted, must not drag its own frame along), and
``K = subtask_term_step - mp_end_step + 1``. Row 0 is the pregrasp. In a new scene the poses to
track are (:func:`transform_segment`)::

    T_world_eef_new[k] = T_world_ref_new @ T_ref_eef[k]
                       = T_world_ref_new @ inv(T_world_ref_src) @ T_world_eef_src[k]

the rule of MoMaGen and MimicGen. For a rotation-symmetric object (``symmetric_object``) the new
object's orientation carries no information, so only its translation is transferred: the
reference used is ``(R_world_ref_src, p_world_ref_new)``, the eef poses keep their source world
orientations and are shifted by ``p_world_ref_new - p_world_ref_src``. Any extra rotation about the
vertical through the object is as valid for such an object; ``free_yaw_rad`` applies one (a sampler
may choose the one that suits the base pose).

Row ``t`` of a demo is observed before action ``t``; step ``num_steps`` is the demo's ``final``
row, so ``subtask_term_step`` may equal ``num_steps``. Static references (a sink) are not in the
recorded object poses; their pose is the demo's initial scene pose.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from momagen.errors import SpecError
from momagen.io.demos import Demo, T_from_pose7
from momagen.sim_backends.base import SimBackend
from momagen.taskspec.task import ROBOT_FRAME, TaskSpec
from momagen.world.geometry import T_from_xyyaw, T_inv, rpy_to_matrix
from momagen.world.robot import SIDES


@dataclass(frozen=True, eq=False)
class ArmSegment:
    """One arm's part of a source phase; steps index the source demo's rows."""

    side: str
    object_ref: str
    """Scene body whose frame the contact motion is expressed in, or ``'robot'`` (the base frame)."""
    attached_obj: str | None
    """Body that must be in this gripper during the phase (checked before it starts)."""
    start_step: int
    """First step of the phase (the previous phase's end, 0 for the first)."""
    mp_end_step: int
    """Last free-space step: the pregrasp."""
    term_step: int
    """End of the contact segment (inclusive; may be the demo's length, the final row)."""
    retract_type: str
    symmetric: bool
    T_ref_eef: np.ndarray
    """(K, 4, 4) eef poses in the reference frame for steps ``mp_end_step .. term_step``."""
    gripper_cmd: np.ndarray
    """(K,) the source's gripper command in [-1, 1] at those steps (the action applied from row k to
    row k + 1; the last row repeats the previous command when it is the final row)."""
    T_world_ref_src: np.ndarray
    """4x4 pose of the reference in the source at ``mp_end_step``."""

    def __post_init__(self) -> None:
        K = self.term_step - self.mp_end_step + 1
        if self.T_ref_eef.shape != (K, 4, 4) or self.gripper_cmd.shape != (K,) or self.T_world_ref_src.shape != (4, 4):
            raise ValueError(f"{self.side} segment: expected T_ref_eef ({K}, 4, 4), gripper_cmd ({K},), "
                             f"T_world_ref_src (4, 4); got {self.T_ref_eef.shape}, {self.gripper_cmd.shape}, "
                             f"{self.T_world_ref_src.shape}")

    @property
    def num_poses(self) -> int:
        """K, the number of contact poses including the pregrasp."""
        return int(self.T_ref_eef.shape[0])

    @property
    def T_ref_pregrasp(self) -> np.ndarray:
        """The source pregrasp (row 0) in the reference frame."""
        return self.T_ref_eef[0]

    @property
    def T_world_pregrasp_src(self) -> np.ndarray:
        """The source pregrasp in the source world."""
        return self.T_world_ref_src @ self.T_ref_eef[0]

    @property
    def acts(self) -> bool:
        """An arm acts in a phase unless it only holds its object (no contact segment)."""
        return self.term_step > self.mp_end_step


@dataclass(frozen=True, eq=False)
class PhaseSegments:
    """One annotated phase: steps ``start_step .. end_step`` of the source, ``None`` for an idle arm."""

    index: int
    type: str
    start_step: int
    end_step: int
    arms: dict[str, ArmSegment | None]

    @property
    def active_sides(self) -> tuple[str, ...]:
        return tuple(s for s in SIDES if self.arms.get(s) is not None)

    @property
    def coordinated(self) -> bool:
        return self.type == "coordinated"

    @property
    def acting(self) -> list[ArmSegment]:
        """The segments of the arms that act in this phase (not idle, not only holding)."""
        return [seg for seg in self.arms.values() if seg is not None and seg.acts]

    @property
    def look_object(self) -> str | None:
        """The object the eyes should see in this phase: the first acting arm's reference object
        (None when the phase's motion is in the robot frame)."""
        return next((seg.object_ref for seg in self.acting if seg.object_ref != ROBOT_FRAME), None)

    @property
    def touched_objects(self) -> set[str]:
        """Every body an arm of this phase reaches for or holds (the execution monitor allows
        pressing on these)."""
        segs = [seg for seg in self.arms.values() if seg is not None]
        return ({seg.attached_obj for seg in segs if seg.attached_obj}
                | {seg.object_ref for seg in segs if seg.object_ref != ROBOT_FRAME})

    @property
    def contact_object(self) -> str | None:
        """The body the grippers touch on purpose in this phase (allowed to collide at contact poses)."""
        for seg in self.acting:
            return seg.attached_obj or (seg.object_ref if seg.object_ref != ROBOT_FRAME else None)
        return None


@dataclass(frozen=True, eq=False)
class SourceMotion:
    """The source demo's configurations (rows of steps 0..T, the final row last) read phase by phase:
    where its operator stood at each pregrasp and how it carried things while it drove."""

    q: np.ndarray
    """(T + 1, n) joint configurations, spec order."""
    phases: tuple[PhaseSegments, ...]
    base_idx: np.ndarray
    """Indices of the base joints (x, y, yaw) in q."""

    @staticmethod
    def of(demo: Demo, phases: tuple[PhaseSegments, ...], base_idx: np.ndarray) -> SourceMotion:
        return SourceMotion(np.concatenate([demo.obs.q, demo.final.q]), phases, base_idx)

    def pregrasp_step(self, i: int) -> int:
        """The source's step at the pregrasp moment of phase ``i`` (its first acting arm's)."""
        steps = [seg.mp_end_step for seg in self.phases[i].acting]
        return min(min(steps), len(self.q) - 1)

    def pregrasp_q(self, i: int) -> np.ndarray:
        """The source's configuration at the pregrasp moment of phase ``i``."""
        return self.q[self.pregrasp_step(i)]

    def carry_pose(self, i: int) -> np.ndarray | None:
        """The source's configuration while it drove in phase ``i`` (its fastest base step between the
        phase start and the pregrasp): how the operator carried what it held. None if it did not drive."""
        start, end = self.phases[i].start_step, self.pregrasp_step(i)
        if end - start < 2:
            return None
        xy = self.q[start:end + 1][:, self.base_idx[:2]]
        speed = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        if speed.max() < 1e-3:
            return None
        return self.q[start + int(np.argmax(speed))]


def _row_T(rows: np.ndarray, final: np.ndarray, step: int) -> np.ndarray:
    """4x4 pose from (T, 7) rows, step T meaning the final row."""
    return T_from_pose7(final[0] if step == rows.shape[0] else rows[step])


def _ref_pose_src(demo: Demo, ref: str, step: int, where: str) -> np.ndarray:
    if ref == ROBOT_FRAME:
        base = demo.final.base_pose[0] if step == demo.num_steps else demo.obs.base_pose[step]
        return T_from_xyyaw(*(float(v) for v in base))
    if ref in demo.obs.object_poses:
        return _row_T(demo.obs.object_poses[ref], demo.final.object_poses[ref], step)
    initial = demo.initial_object_poses()
    if ref in initial:  # static bodies are not recorded: they do not move
        return initial[ref]
    raise SpecError(str(demo.path), where, f"reference '{ref}' is neither a body of the demo's scene nor "
                                           f"'{ROBOT_FRAME}' (bodies: {', '.join(initial)})")


def segment_source(demo: Demo, task: TaskSpec) -> tuple[PhaseSegments, ...]:
    """Cut ``demo`` into the phases of ``task``'s annotation (see the module docstring).

    Raises :class:`SpecError` naming the demo file and the phase when the annotated steps do not fit
    the demo (``start <= mp_end_step <= subtask_term_step <= num_steps``) or a reference is unknown."""
    spec, T = task.robot, demo.num_steps
    for i, phase in enumerate(task.phases):
        if not phase.recorded:
            raise SpecError(task.path, f"annotation.phases[{i}]", "has no recorded steps (mp_end_step, "
                                                                  "subtask_term_step); record the source demo first")
    slices = spec.action_slices()
    out: list[PhaseSegments] = []
    start = 0
    for i, phase in enumerate(task.phases):
        arms: dict[str, ArmSegment | None] = {}
        for side in SIDES:
            a = phase.arms.get(side)
            if a is None:
                arms[side] = None
                continue
            where = f"annotation.phases[{i}].{side}"
            if not start <= a.mp_end_step <= a.subtask_term_step <= T:
                raise SpecError(str(demo.path), where, f"steps must satisfy phase start {start} <= mp_end_step "
                                                       f"{a.mp_end_step} <= subtask_term_step {a.subtask_term_step} "
                                                       f"<= demo length {T}")
            if a.object_ref is None:
                raise SpecError(str(demo.path), f"{where}.object_ref", "an active arm needs a reference frame")
            steps = np.arange(a.mp_end_step, a.subtask_term_step + 1)
            j = SIDES.index(side)
            T_world_ref_src = _ref_pose_src(demo, a.object_ref, a.mp_end_step, f"{where}.object_ref")
            T_ref_world = T_inv(T_world_ref_src)
            T_ref_eef = np.stack([T_ref_world @ _row_T(demo.obs.eef_pose[:, j], demo.final.eef_pose[:, j], int(t))
                                  for t in steps])
            gripper = demo.actions[np.minimum(steps, T - 1), slices[f"{side}_gripper"]].reshape(-1)
            arms[side] = ArmSegment(side, a.object_ref, a.attached_obj, start, a.mp_end_step, a.subtask_term_step,
                                    a.retract_type, a.symmetric_object, T_ref_eef, gripper.astype(float), T_world_ref_src)
        out.append(PhaseSegments(i, phase.type, start, phase.end_step, arms))
        start = phase.end_step
    return tuple(out)


def effective_reference(seg: ArmSegment, T_world_ref_new: np.ndarray, free_yaw_rad: float = 0.0) -> np.ndarray:
    """The reference frame the contact poses are attached to in the new scene.

    ``T_world_ref_new`` itself, except for symmetric objects: the source orientation rotated by
    ``free_yaw_rad`` about world z, at the new position."""
    T = np.asarray(T_world_ref_new, float)
    if T.shape != (4, 4):
        raise ValueError(f"T_world_ref_new must be 4x4, got shape {T.shape}")
    if not seg.symmetric or seg.object_ref == ROBOT_FRAME:
        return T
    out = seg.T_world_ref_src.copy()
    out[:3, :3] = rpy_to_matrix(0.0, 0.0, free_yaw_rad) @ out[:3, :3]
    out[:3, 3] = T[:3, 3]
    return out


def transform_segment(seg: ArmSegment, T_world_ref_new: np.ndarray, free_yaw_rad: float = 0.0) -> np.ndarray:
    """(K, 4, 4) world eef targets ``effective_reference(...) @ T_ref_eef[k]`` (module docstring)."""
    return effective_reference(seg, T_world_ref_new, free_yaw_rad) @ seg.T_ref_eef


def pregrasp_world(seg: ArmSegment, T_world_ref_new: np.ndarray, free_yaw_rad: float = 0.0) -> np.ndarray:
    """4x4 pregrasp in the new scene: row 0 of :func:`transform_segment`."""
    return effective_reference(seg, T_world_ref_new, free_yaw_rad) @ seg.T_ref_pregrasp


def reference_pose(backend_or_poses: SimBackend | Mapping[str, np.ndarray], seg: ArmSegment,
                   T_world_base: np.ndarray | None = None) -> np.ndarray:
    """``T_world_ref_new``: the reference object's current pose (from a backend or a name -> 4x4
    mapping), or ``T_world_base`` for ``'robot'`` (default with a backend: its current base pose)."""
    if seg.object_ref == ROBOT_FRAME:
        if T_world_base is not None:
            return np.asarray(T_world_base, float)
        if isinstance(backend_or_poses, SimBackend):
            return T_from_xyyaw(*backend_or_poses.base_pose())
        raise ValueError(f"the {seg.side} arm's reference is the robot frame: pass T_world_base")
    if isinstance(backend_or_poses, SimBackend):
        return backend_or_poses.object_pose(seg.object_ref)
    if seg.object_ref not in backend_or_poses:
        raise KeyError(f"no pose for reference '{seg.object_ref}' (have: {', '.join(backend_or_poses)})")
    return np.asarray(backend_or_poses[seg.object_ref], float)


def subsample_indices(num_poses: int, m: int) -> np.ndarray:
    """Up to ``m`` row indices in ``1 .. num_poses - 1`` (the contact poses after the pregrasp): the
    ends of ``m`` equal stretches, so the last pose is always in; all of them when there are at most ``m``."""
    if num_poses <= 1 or m <= 0:
        return np.zeros(0, dtype=int)
    if num_poses - 1 <= m:
        return np.arange(1, num_poses)
    return np.ceil(np.arange(1, m + 1) * (num_poses - 1) / m).astype(int)


def subsample_contact(T_world_eef: np.ndarray, m: int) -> np.ndarray:
    """(<= m, 4, 4) contact poses for a quick IK feasibility check (see :func:`subsample_indices`)."""
    return T_world_eef[subsample_indices(T_world_eef.shape[0], m)]

