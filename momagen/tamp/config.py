"""Generation settings: one typed, documented, strictly merged config stored with every dataset."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from momagen.errors import SpecError, UnknownNameError, read_yaml
from momagen.sim_backends.base import GRASP_MODES

DEFAULT_BACKEND = "pybullet"


@dataclass(frozen=True)
class GenerationConfig:
    """Budgets and thresholds of one generation run. Times in s, distances in m, angles in rad."""

    backend: str = ""
    """Simulator backend to generate on (a name of :func:`momagen.sim_backends.available_backends`:
    ``pybullet``, ``sapien``). Empty: ``pybullet``. ``--backend`` on the command line wins over it
    (:meth:`backend_name`). Replays of the dataset then use this backend unless told otherwise."""
    max_nodes_per_attempt: int = 2000
    """Search nodes (sampled candidates of any kind) an attempt may expand before it times out."""
    max_seconds_per_attempt: float = 180.0
    """Wall time an attempt may take before it is classified ``timeout``."""
    base_candidates: int = 200
    """Base poses sampled per navigation (ranked cheaply; IK runs only for the best)."""
    base_ik_top_k: int = 40
    """Best-ranked base candidates that may go on to torso and arm IK, in rank order until one
    yields a plan (IK costs ~5 ms per candidate; at D1/D2 the best 6 often all fail)."""
    torso_candidates: int = 2
    """Torso (eyes) solutions tried per base candidate."""
    arm_ik_candidates: int = 2
    """Arm IK solutions tried per torso candidate."""
    contact_subsample: int = 5
    """Transformed contact poses checked by IK besides the pregrasp."""
    visibility_threshold: float = 0.15
    """Hard visibility: fraction of the target's surface sample points in the eyes frustum and
    unoccluded at arrival (a large target such as a sink is never fully in view up close)."""
    plans_per_phase: int = 3
    """Candidate plans of one phase that are executed before the search backs up to the previous
    phase (each execution costs simulation time; IK and planning failures do not count)."""
    backtrack_phases: bool = True
    """Whether a phase that finds no plan backs up into the previous phase's other plans. False is
    the paper's loop (its Algorithm 1 goes through the subtasks once, with up to 3 navigation
    retries each): the first executed plan of a phase is kept, and the attempt fails where a later
    phase does (``configs/paper_budget.yaml``)."""
    visibility_points: int = 48
    """Points sampled on the target's surface for ray-cast visibility."""
    base_plan_checks: int = 40_000
    """OMPL budget of one base path, in validity checks (about 1.7 s at the ~24 000 checks/s
    measured on an apartment base problem): a count, unlike a time limit, gives the same plan on
    any machine and under any load."""
    base_margin_m: float = 0.02
    """Clearance the base link keeps from the scene in the planning world (stances, driving poses,
    base paths): the base lags its commanded path, and with none it pressed on the dining table's
    legs at up to 5 kN (pick_cup D1, seed 0), an ``execution_collision``. The hands keep no margin:
    1 cm on every scene shape leaves pick_cup's pregrasps over the table without IK solutions."""
    arm_plan_checks: int = 20_000
    """OMPL budget of one arm (and torso) path, in validity checks (half the base budget)."""
    drive_speed: float = 0.7
    """Fraction of the base velocity limits used when executing a base path."""
    arm_speed: float = 0.6
    """Fraction of the joint velocity limits used when executing an arm path."""
    interpolation_step_m: float = 0.005
    """Task-space interpolation (``approach: interpolate`` methods): metres per control step."""
    interpolation_step_rad: float = 0.02
    """... and radians of eef rotation per control step."""
    route_cell_m: float = 0.1
    """Cell size of the grid on which a base route that keeps the target in sight is searched
    (:mod:`~momagen.tamp.routes`) when the planned path runs where the target is hidden."""
    route_hidden_weight: float = 3.0
    """Extra cost of a metre driven with the target hidden, over the metre itself: a detour of up
    to this many metres is worth one metre of the target in sight."""
    nav_visibility_every: int = 5
    """Render the eyes camera (at its own resolution) on every k-th navigation frame for the
    paper's visibility metric."""
    replay_audit: float = 0.1
    """Share of successful demos re-run open loop from their initial scene (the replay audit of
    :mod:`momagen.executors.attempt`): one that does not reach success so fails its attempt. The
    demo kept is always the search's own pass. A demo whose pass the backend cannot vouch for
    (``SimBackend.pass_repeats`` False: on PyBullet a teleport undone in the world being run that
    moved a body, or the robot while it touched something) is re-run whatever this share, unless
    it is 0 (no audit at all). (Before PyBullet's restores were exact, a pass that backtracked
    repeated only approximately, and 1 to 5 of 20 tidy_table successes failed to replay.)"""
    grasp_mode: str = ""
    """Grasp model of the backend while generating (see BackendConfig): ``physical`` (objects held
    by finger friction and force) or ``assisted`` (a fixed joint once both fingers touch, like
    OmniGibson's assisted grasping). Empty: the task's own (``sim: {grasp_mode: ...}`` in its
    ``task.yaml``), which is ``physical`` unless the task says otherwise."""
    contact_erp: float = 0.1
    """Contact error reduction of the backend while generating and recording source demos (see
    BackendConfig, whose default is 0.5). With friction grasps at 0.5, a squeezed plate rim pushed
    back out of the fingers' penetration jumps out of the pinch as the base starts to drive
    (put_dishes_away's recording lost both plates at 1 of 3 operator seeds; at 0.1, 0 of 3, and
    pick_cup and tidy_table recorded at 3 of 3 seeds with either)."""
    solver_iterations: int = 100
    """Constraint-solver iterations of the backend while generating and recording source demos (see
    BackendConfig, whose default is 20). The joint motors are solved by the same iterations, and
    the torso carries both arms. Replaying the arm move of tidy_table D1 attempt 16 with only the
    floor, torso_joint3 falls 0.48 rad behind its command with 20, 0.011 with 60 and 0.007 with 100
    (the reach of ``tests/test_sim_backends.py``: 0.28, 0.021, 0.011); with 20, 5 of tidy_table D1's
    30 attempts failed at the start of contact, the hand pushed into the teacup or the counter, and
    all 5 succeed with 60. A control step in tidy_table's
    room costs 0.7 ms with 20 and 1.6 ms with 100. Source demos must be recorded with the value
    used here: how an assisted grasp seats the object differs (the pan sits 13 mm higher in the
    hand with 100 than with 20), and the contact poses carry that over. The count is PyBullet's
    (PGS); SAPIEN runs at most 32 PhysX TGS position iterations for it
    (``sapien_backend.tgs_position_iterations``; datasets record what ran as ``solver``)."""

    def backend_name(self, cli: str | None = None) -> str:
        """The backend to run: ``cli`` (the ``--backend`` flag) if given, else this config's
        ``backend``, else ``pybullet``. An unregistered name is an :class:`UnknownNameError` listing
        the registered ones."""
        from momagen.sim_backends import available_backends

        name = cli or self.backend or DEFAULT_BACKEND
        if name not in available_backends():
            raise UnknownNameError("backend", name, available_backends())
        return name

    def backend_overrides(self) -> dict[str, Any]:
        """The BackendConfig settings this config fixes for generation."""
        out: dict[str, Any] = {"solver_iterations": self.solver_iterations, "contact_erp": self.contact_erp}
        if self.grasp_mode:
            out["grasp_mode"] = self.grasp_mode
        return out

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def load_config(path: str | Path | None, overrides: dict[str, Any] | None = None) -> GenerationConfig:
    """Defaults, then a YAML file's keys, then ``overrides``; unknown keys are errors."""
    data: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        loaded = read_yaml(path, "config") or {}
        if not isinstance(loaded, dict):
            raise SpecError(path, None, "a config file is a mapping of settings")
        data.update(loaded)
    data.update(overrides or {})
    where = str(path) if path is not None else "config"
    valid = {f.name: f for f in fields(GenerationConfig)}
    for key, value in data.items():
        if key not in valid:
            raise SpecError(where, key, f"unknown setting; valid ones are {', '.join(sorted(valid))}")
        default = getattr(GenerationConfig, key)
        kind = type(default)
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
            data[key] = value
        if not isinstance(value, kind) or (kind in (int, float) and isinstance(value, bool)):
            raise SpecError(where, key, f"expected a {kind.__name__} like {default!r}, got {value!r}")
        if isinstance(value, (int, float)) and not isinstance(value, bool) and (not math.isfinite(value) or value < 0):
            raise SpecError(where, key, f"must be a non-negative number, got {value!r}")
    if data.get("grasp_mode", "") not in ("", *GRASP_MODES):
        raise SpecError(where, "grasp_mode", f"must be one of {', '.join(GRASP_MODES)} (or empty: the task's), "
                                             f"got {data['grasp_mode']!r}")
    if data.get("backend", ""):
        from momagen.sim_backends import available_backends

        if data["backend"] not in available_backends():
            raise SpecError(where, "backend", f"unknown backend '{data['backend']}'; valid backends are: "
                                              f"{', '.join(available_backends())} (or empty: {DEFAULT_BACKEND})")
    return _check_ranges(GenerationConfig(**data), path)


# Per setting: (lowest, highest, whether the lowest itself is allowed). Every setting not listed is
# only type-checked by load_config (booleans, strings) or is a non-negative number (load_config).
CONFIG_RANGES: dict[str, tuple[float, float | None, bool]] = {
    "max_nodes_per_attempt": (1, None, True),
    "max_seconds_per_attempt": (0.0, None, False),
    "base_candidates": (1, None, True),
    "base_ik_top_k": (1, None, True),
    "torso_candidates": (1, None, True),
    "arm_ik_candidates": (1, None, True),
    "contact_subsample": (0, None, True),
    "visibility_threshold": (0.0, 1.0, True),
    "plans_per_phase": (1, None, True),
    "visibility_points": (1, None, True),
    "base_plan_checks": (1, None, True),
    "arm_plan_checks": (1, None, True),
    "drive_speed": (0.0, 1.0, False),
    "arm_speed": (0.0, 1.0, False),
    "interpolation_step_m": (0.0, None, False),
    "interpolation_step_rad": (0.0, None, False),
    "route_cell_m": (0.0, None, False),
    "route_hidden_weight": (0.0, None, True),
    "nav_visibility_every": (1, None, True),
    "replay_audit": (0.0, 1.0, True),
    "contact_erp": (0.0, 1.0, False),
    "solver_iterations": (1, None, True),
}


def _check_ranges(config: GenerationConfig, file: str | Path | None) -> GenerationConfig:
    """``config`` if every budget, stride and fraction is in its range, else a :class:`SpecError`
    naming ``file`` (or ``config`` for the defaults), the field and the range."""
    for name, (low, high, low_ok) in CONFIG_RANGES.items():
        value = getattr(config, name)
        above = value >= low if low_ok else value > low
        if not above or (high is not None and value > high):
            lower = f"at least {low}" if low_ok else f"greater than {low}"
            expected = lower if high is None else f"{lower} and at most {high}"
            raise SpecError(file if file is not None else "config", name, f"must be {expected}, got {value!r}")
    return config


def audit_summary(attempt_log: list[dict], rate: float | None) -> dict:
    """The replay audit over an attempt log: its rate, how many successes of the search it re-ran,
    how many of those reached success open loop, how many it re-ran because the backend could not
    vouch for their pass, and the largest state differences it saw between a re-run and the kept
    pass (None: nothing audited)."""
    audits = [e["audit"] for e in attempt_log if e.get("audit")]
    return {"rate": rate, "audited": len(audits), "passed": sum(bool(a["ok"]) for a in audits),
            "unvouched": sum(not a.get("vouched", True) for a in audits),
            "max_q_diff": max((a["max_q_diff"] for a in audits), default=None),
            "max_object_diff_m": max((a["max_object_diff_m"] for a in audits), default=None)}
