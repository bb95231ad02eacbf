"""Arm samplers of the search: collision-free pregrasp IK whose contact poses are reachable too, and
the paper's gate (may the robot manipulate from where it stands?).

Like :mod:`.samplers`, each sampler takes an explicit ``numpy.random.Generator`` and yields
configurations or :class:`~.samplers.Rejection` records (stages ``arm_ik``, ``arm_collision``,
``contact_ik``, ``contact_collision``, with the colliding pairs and the configuration reached in
their values); none knows about the search tree or about logging.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from momagen.planning.collision import CollisionWorld
from momagen.planning.kinematics import IKOptions, IKResult, Kinematics
from momagen.sim_backends.base import SimBackend
from momagen.tamp.samplers import Rejection, distinct_solution, torso_candidates
from momagen.tamp.visibility import make_visibility_fn, object_surface_points


def _spread(n: int, k: int) -> list[int]:
    """Indices of up to ``k`` of ``n`` items spread evenly, the last one included."""
    m = min(n, max(k, 0))
    return [math.ceil((j + 1) * n / m) - 1 for j in range(m)]


def _at_share(items: Sequence[np.ndarray], k: int, n: int) -> np.ndarray:
    """The item of ``items`` at the same share of its length as index ``k`` of ``n``."""
    return items[math.ceil((k + 1) * len(items) / n) - 1]


def _solve(kin: Kinematics, sides: list[str], poses: dict[str, np.ndarray], seed: np.ndarray, rng: np.random.Generator,
           with_torso: bool, options: IKOptions) -> tuple[IKResult, str]:
    """One IK solve for the acting arms; returns the result and the side that failed ('' if none)."""
    if len(sides) == 2 and with_torso:
        result = kin.solve_bimanual(poses["left"], poses["right"], seed, rng, options)
        return result, "" if result.success else "left and right"
    q, result = seed, None
    for side in sides:
        solve = kin.solve_arm_torso if with_torso else kin.solve_arm
        result = solve(side, poses[side], q, rng, options)
        if not result.success:
            return result, side
        q = result.q
    return result, ""  # type: ignore[return-value]


def _pregrasp(kin: Kinematics, world: CollisionWorld, poses: dict[str, np.ndarray], seed: np.ndarray,
              rng: np.random.Generator, with_torso: bool, options: IKOptions, i: int) -> np.ndarray | Rejection:
    """The pregrasp solve of one seed (number ``i``) for the eef poses ``poses``, collision-checked."""
    result, failed = _solve(kin, [s for s in kin.spec.arms if s in poses], poses, seed, rng, with_torso, options)
    if failed:
        return Rejection("arm_ik", f"pregrasp of the {failed} arm: {result.reason}",
                         {"seed": i, "pos_err_m": result.pos_err_m, "rot_err_rad": result.rot_err_rad, "q": result.q})
    report = world.check(result.q)
    if report.in_collision:
        pairs = report.self_pairs + report.scene_pairs + report.attached_pairs
        return Rejection("arm_collision", f"pregrasp configuration collides: {pair_list(pairs)}",
                         {"seed": i, "pairs": pairs, "q": result.q})
    return result.q


def pair_list(pairs: Sequence[tuple[str, str]]) -> str:
    """Every colliding pair, ``a × b`` comma separated (the log names all of them, not a few)."""
    return ", ".join(f"{a} × {b}" for a, b in pairs)


def _contact_pairs(world: CollisionWorld, sides: list[str], target_object: str) -> set[frozenset[str]]:
    """Pairs that may touch at contact poses: the acting grippers' palm and fingers, and what they hold,
    against the target object."""
    spec = world.spec
    names = {n for s in sides for n in (spec.arms[s].palm_link, *spec.arms[s].finger_links)}
    names |= {world.attached[s][0] for s in sides if s in world.attached}
    return {frozenset((n, target_object)) for n in names}


def arm_ik_candidates(kin: Kinematics, world: CollisionWorld, q: np.ndarray, side_targets: dict[str, list[np.ndarray]],
                      rng: np.random.Generator, with_torso: bool, n_seeds: int, *, target_object: str | None = None,
                      max_contacts: int = 3, options: IKOptions | None = None,
                      hold: dict[str, np.ndarray] | None = None) -> Iterator[np.ndarray | Rejection]:
    """Full configurations at the pregrasp for which every subsampled contact pose is reachable too.

    ``side_targets[side]`` is that arm's pregrasp ``T_world_eef`` first, then its contact poses; up
    to ``max_contacts`` of those are kept, evenly spread, the last included (the two arms' lists
    are paired by their position along the list). Per seed (``q`` itself, then 'untucked' arms,
    then random perturbations of them, the torso too when ``with_torso``): the pregrasp by
    :meth:`Kinematics.solve_bimanual` (both arms with the torso), :meth:`~Kinematics.solve_arm_torso`
    (one) or arm-only solves; then the contact poses by arm-only solves chained from the pregrasp
    (the torso holds still during contact replay), without restarts so that the chain stays on
    one IK branch. The pregrasp must be collision-free (``world.check``); at contact poses, the
    collision pairs between the acting grippers (palm, fingers, held bodies) and ``target_object``
    are ignored, because contact touches the object on purpose; without ``target_object``
    contact poses are not collision-checked. ``hold`` maps arms that only hold an object in this
    phase to the eef pose ``T_world_eef`` they keep at the pregrasp: with ``with_torso`` they are
    solved with the acting arms, so that a torso turned for the acting arm does not push the held
    object into the furniture; a seed for which that fails (often the elbow meets the bent torso)
    is solved again with those arms left as they are in ``q``. Distinct solutions are yielded;
    every failed seed is a :class:`Rejection` (``arm_ik``, ``arm_collision``, ``contact_ik``,
    ``contact_collision``).
    """
    spec = kin.spec
    sides = [s for s in spec.arms if side_targets.get(s)]
    if not sides:
        raise ValueError(f"side_targets must give at least one pose list for the sides {', '.join(spec.arms)}")
    options = options or IKOptions(max_restarts=2)
    chain = replace(options, max_restarts=0)
    contacts = {s: list(side_targets[s][1:]) for s in sides}
    n_contacts = max(len(c) for c in contacts.values())
    picks = _spread(n_contacts, max_contacts)
    hold = {s: T for s, T in (hold or {}).items() if s not in sides} if with_torso else {}
    acting = {s: side_targets[s][0] for s in sides}
    variants = [acting | hold, acting] if hold else [acting]  # held arms kept first, else left as they are
    moving = np.concatenate([spec.group_indices(f"{s}_arm") for s in sides]
                            + ([spec.group_indices("torso")] if with_torso else []))
    lo, hi = spec.limits(tuple(spec.joint_names[i] for i in moving))
    solved = np.concatenate([moving] + [spec.group_indices(f"{s}_arm") for s in hold])  # what tells solutions apart
    untucked = spec.keyframe_q("untucked")
    allowed = _contact_pairs(world, sides, target_object) if target_object else set()
    found: list[np.ndarray] = []
    for i in range(n_seeds):
        seed = np.array(q, float)
        if i >= 1:
            seed[moving] = untucked[moving] if i == 1 else np.clip(untucked[moving] + rng.normal(0.0, 0.4, len(moving)), lo, hi)
        for targets in variants:
            q_pre = _pregrasp(kin, world, targets, seed, rng, with_torso, options, i)
            if not isinstance(q_pre, Rejection):
                break
        if isinstance(q_pre, Rejection):
            yield q_pre
            continue
        q_k, failure = q_pre, None
        for k in picks:
            poses = {s: _at_share(contacts[s], k, n_contacts) for s in sides if contacts[s]}
            result, failed = _solve(kin, list(poses), poses, q_k, rng, False, chain)
            if failed:
                failure = Rejection("contact_ik", f"contact pose {k} of the {failed} arm: {result.reason}",
                                    {"seed": i, "contact": k, "pos_err_m": result.pos_err_m, "q": result.q})
                break
            q_k = result.q
            if target_object is not None:
                report = world.check(q_k)
                pairs = [p for p in report.self_pairs + report.scene_pairs + report.attached_pairs
                         if frozenset(p) not in allowed]
                if pairs:
                    failure = Rejection("contact_collision", f"contact pose {k} collides: {pair_list(pairs)}",
                                        {"seed": i, "contact": k, "pairs": tuple(pairs), "q": q_k})
                    break
        if failure is not None:
            yield failure
            continue
        if distinct_solution(q_pre, found, solved, 1e-2):
            found.append(q_pre)
            yield q_pre


# ---------------------------------------------------------------------------------------------- gate
@dataclass(frozen=True)
class GateResult:
    """Outcome of :func:`gate`; unpacks as ``ok, reason``. ``q``: the configuration that passed
    (current base, torso possibly re-aimed, arms at the pregrasp), else None."""

    ok: bool
    reason: str
    q: np.ndarray | None = None
    visible_fraction: float = 0.0

    def __iter__(self) -> Iterator[Any]:
        return iter((self.ok, self.reason))


def gate(kin: Kinematics, world: CollisionWorld, backend: SimBackend, q_current: np.ndarray,
         targets: dict[str, list[np.ndarray]], look_point: np.ndarray, threshold: float, *, object_name: str,
         rng: np.random.Generator, n_seeds: int = 2, max_contacts: int = 3, n_points: int = 64,
         n_torso: int = 4) -> GateResult:
    """The paper's gate: may the robot manipulate from where it stands, without navigating?

    Visible: the ray-cast visible fraction of ``object_name`` from the current eyes pose is at
    least ``threshold``, or becomes so after a look-at adjustment of the torso alone
    (:func:`torso_candidates`, ``n_torso`` solves). Reachable: :func:`arm_ik_candidates` with the
    base and that torso fixed yields a collision-free pregrasp whose (up to ``max_contacts``)
    contact poses are reachable. Visibility is tested first, being cheaper.
    """
    spec = kin.spec
    points = object_surface_points(backend.scene.body(object_name), n_points, rng)
    visibility = make_visibility_fn(backend, spec, object_name, points)
    q = np.array(q_current, float)
    fraction = visibility(q)
    if fraction < threshold:
        adjusted = next((c for c in torso_candidates(kin, q, look_point, rng, n_torso, visibility_fn=visibility,
                                                     min_visible_fraction=threshold)
                         if not isinstance(c, Rejection)), None)
        if adjusted is None:
            return GateResult(False, f"target not visible from the current eyes pose (fraction {fraction:.2f} < "
                                     f"{threshold:.2f}) and no look-at of the torso makes it so", None, fraction)
        q, fraction = adjusted, visibility(adjusted)
    last = "no IK seed tried"
    for item in arm_ik_candidates(kin, world, q, targets, rng, False, n_seeds, target_object=object_name,
                                  max_contacts=max_contacts):
        if isinstance(item, Rejection):
            last = item.reason
            continue
        return GateResult(True, f"pregrasp reachable and target visible (fraction {fraction:.2f}) from the current base",
                          item, fraction)
    return GateResult(False, f"pregrasp not reachable from the current base: {last}", None, fraction)
