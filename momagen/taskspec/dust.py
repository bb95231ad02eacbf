"""Dust on a container's floor and a tool that wipes it off: the state of ``dust_removed``.

Dust is virtual: ``count`` point markers laid on the floor of a body (the frying pan) in that
body's frame, so they move with it. A marker is removed for good only by scrubbing: in a control
step in which the tool touches the container (a simulator contact pressing with at least
:data:`SCRUB_FORCE_N`, at a point of the bristle block near the container's floor) and the
bristles move along the floor (at least :data:`SCRUB_MOVE_M` since the previous step, in the
container's frame), the markers within :data:`TOUCH_DISTANCE_M` of the bristle block are wiped.
Bristles hovering over the floor, however close, remove nothing. Nothing is added to the simulator,
so dust costs no contacts of its own; it is evaluated once per control step.

* Layout: a sunflower (Vogel) spiral, ``r_i = R sqrt((i + 0.5) / N)``, ``theta_i = i * golden
  angle``, which covers a disc evenly for any ``N`` and depends on nothing but ``N`` and ``R``, so
  every run of a task has the same dust.
* Floor: the top of the highest shape whose footprint covers the body's origin (the pan's bottom
  disc). Markers sit on it.
* Bristles: the tool's lowest shape (the brush's bristle block), as its oriented bounding box in
  the tool frame; distance from a marker to that box is exact for boxes and conservative for
  cylinders and spheres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from momagen.world.bodies import BodySpec, Shape, shape_bounds, shape_half_extents
from momagen.world.geometry import T_inv

TOUCH_DISTANCE_M = 0.01
"""While scrubbing, a marker this close (m) to the bristle block is wiped: where the block presses, its 1 cm
bristles bend flat on the floor (with 3 mm, only the lowest edge of the tilted block wiped, 9-11 of 16 markers)."""
SCRUB_FORCE_N = 0.5
"""Least normal force (N) of a tool-container contact that counts as the bristles pressing on the floor."""
SCRUB_MOVE_M = 3e-4
"""Least motion (m per control step, 9 mm/s at 30 Hz) of the bristles along the floor that counts as scrubbing."""
CONTACT_MARGIN_M = 0.005
"""A contact point counts as the bristles' when it lies within this (m) of the bristle block and of the floor."""
GOLDEN_ANGLE_RAD = math.pi * (3.0 - math.sqrt(5.0))


def sunflower_disc(count: int, radius_m: float) -> np.ndarray:
    """``count`` points (count x 2, m) spread evenly over a disc of ``radius_m`` centred at the origin."""
    i = np.arange(count, dtype=float)
    r = radius_m * np.sqrt((i + 0.5) / count)
    theta = i * GOLDEN_ANGLE_RAD
    return np.stack([r * np.cos(theta), r * np.sin(theta)], axis=1)


def floor_height_m(body: BodySpec) -> float:
    """Height (m, body frame) of the floor of a container: the top of the highest colliding shape
    whose footprint contains the body origin; 0 if there is none."""
    tops = [hi[2] for lo, hi in map(shape_bounds, (s for s in body.shapes if s.collide))
            if lo[0] <= 0.0 <= hi[0] and lo[1] <= 0.0 <= hi[1]]
    return float(max(tops)) if tops else 0.0


def bristle_shape(tool: BodySpec) -> Shape:
    """The tool's lowest colliding shape (its working end when it lies as specified)."""
    shapes = [s for s in tool.shapes if s.collide] or list(tool.shapes)
    return min(shapes, key=lambda s: float(shape_bounds(s)[0][2]))


def distance_to_box(points_world: np.ndarray, T_world_box: np.ndarray, half_extents: np.ndarray) -> np.ndarray:
    """Euclidean distance (N,) from points (N x 3) to an oriented box (0 inside)."""
    local = (points_world - T_world_box[:3, 3]) @ T_world_box[:3, :3]
    outside = np.abs(local) - half_extents
    return np.linalg.norm(np.maximum(outside, 0.0), axis=1)


@dataclass
class DustState:
    """Markers in the container's body frame (N x 3, m) and which of them are gone."""

    positions_body: np.ndarray
    removed: np.ndarray

    @property
    def count(self) -> int:
        return int(self.removed.size)

    @property
    def removed_count(self) -> int:
        return int(self.removed.sum())

    @property
    def fraction_removed(self) -> float:
        return self.removed_count / self.count if self.count else 0.0

    def to_dict(self) -> dict[str, object]:
        return {"count": self.count, "removed": self.removed_count, "fraction_removed": round(self.fraction_removed, 4)}


class Dust:
    """The dust on ``container`` and the bristles of ``tool`` that remove it."""

    def __init__(self, container: BodySpec, tool: BodySpec, count: int, radius_m: float) -> None:
        xy = sunflower_disc(count, radius_m)
        z = np.full((count, 1), floor_height_m(container))
        self.state = DustState(np.hstack([xy, z]), np.zeros(count, dtype=bool))
        bristles = bristle_shape(tool)
        self.T_tool_bristles = bristles.T_body_shape.copy()
        self.bristle_half_extents = shape_half_extents(bristles)
        self.floor_z = float(z[0, 0]) if count else 0.0
        self._last_bristles: np.ndarray | None = None  # bristle centre in the container frame, last update

    def positions_world(self, T_world_container: np.ndarray) -> np.ndarray:
        """Marker positions (N x 3, m) in the world for the container's current pose."""
        return self.state.positions_body @ T_world_container[:3, :3].T + T_world_container[:3, 3]

    def scrubbing(self, T_world_container: np.ndarray, T_world_tool: np.ndarray,
                  contacts: Sequence[tuple[np.ndarray, float]]) -> bool:
        """Whether the bristles press on the floor and move along it now. ``contacts``: (position (3,)
        world, normal force N) of the tool's contacts with the container in the last physics step."""
        T_world_bristles = T_world_tool @ self.T_tool_bristles
        centre = (T_inv(T_world_container) @ np.append(T_world_bristles[:3, 3], 1.0))[:3]
        moved = np.inf if self._last_bristles is None else float(np.linalg.norm(centre[:2] - self._last_bristles[:2]))
        self._last_bristles = centre
        pressing = [p for p, force in contacts if force >= SCRUB_FORCE_N]
        if not pressing or moved < SCRUB_MOVE_M:
            return False
        pts = np.asarray(pressing, float).reshape(-1, 3)
        on_bristles = distance_to_box(pts, T_world_bristles, self.bristle_half_extents) <= CONTACT_MARGIN_M
        floor_z = (pts - T_world_container[:3, 3]) @ T_world_container[:3, 2] - self.floor_z
        return bool(np.any(on_bristles & (np.abs(floor_z) <= CONTACT_MARGIN_M)))

    def update(self, T_world_container: np.ndarray, T_world_tool: np.ndarray,
               contacts: Sequence[tuple[np.ndarray, float]]) -> int:
        """Remove the markers the bristles wipe now (see the module docstring); returns how many."""
        left = ~self.state.removed
        if not self.scrubbing(T_world_container, T_world_tool, contacts) or not left.any():
            return 0
        d = distance_to_box(self.positions_world(T_world_container)[left], T_world_tool @ self.T_tool_bristles,
                            self.bristle_half_extents)
        hit = np.flatnonzero(left)[d <= TOUCH_DISTANCE_M]
        self.state.removed[hit] = True
        return int(hit.size)
