"""The pieces every scene is made of: primitive shapes and the rigid bodies built from them.

A :class:`BodySpec` is what an object kind (:mod:`momagen.world.assets`) returns and what a
:class:`~momagen.world.scene.SceneSpec` holds; backends, the planning world and recordings read
the same shapes, so what the planner avoids is what the simulator collides with.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

SHAPE_KINDS = ("box", "cylinder", "sphere")


@dataclass(frozen=True)
class Shape:
    """A primitive in its body's frame.

    ``size``: box -> full extents (x, y, z); cylinder -> (radius, length along z); sphere -> (radius,).
    ``collide`` False makes a visual-only shape (e.g. dust markers drawn on a pan).
    """

    kind: str
    size: tuple[float, ...]
    T_body_shape: np.ndarray = field(default_factory=lambda: np.eye(4))
    rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)
    collide: bool = True


@dataclass(frozen=True)
class BodySpec:
    """One rigid body. ``mass`` 0 means static (furniture, walls). Friction is Coulomb's mu."""

    name: str
    kind: str
    shapes: tuple[Shape, ...]
    T_world_body: np.ndarray
    mass: float = 0.0
    friction: float = 0.8
    category: str = "object"  # structure | furniture | object | obstacle
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def is_static(self) -> bool:
        return self.mass <= 0.0

    def with_pose(self, T_world_body: np.ndarray) -> BodySpec:
        return replace(self, T_world_body=np.array(T_world_body, dtype=float))


def shape_half_extents(shape: Shape) -> np.ndarray:
    """Half extents (3,) of a shape's bounding box in its own frame (m)."""
    if shape.kind == "box":
        return np.asarray(shape.size, float) / 2.0
    if shape.kind == "cylinder":
        return np.array([shape.size[0], shape.size[0], shape.size[1] / 2.0])
    return np.full(3, shape.size[0])


def shape_bounds(shape: Shape) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds (min, max), each (3,), of a shape's bounding box in its owner's frame (m)."""
    extent = np.abs(shape.T_body_shape[:3, :3]) @ shape_half_extents(shape)
    return shape.T_body_shape[:3, 3] - extent, shape.T_body_shape[:3, 3] + extent
