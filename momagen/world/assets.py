"""The object library: every body kind a scene can name, built from boxes, cylinders and spheres.

A kind is a function of a few parameters (sizes in m, mass in kg) returning shapes in the body
frame, whose origin is the bottom centre of the body. Concave objects (cup, pan, sink, shelf,
bin) are compositions of convex primitives, which is exact for collision, keeps contacts cheap
in every backend, and needs no mesh decomposition step.

New kinds are added with :func:`register_kind`; a scene names them by key.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from momagen.errors import SpecError, UnknownNameError
from momagen.world.bodies import BodySpec, Shape
from momagen.world.geometry import T_from_xyz_rpy

Rgba = tuple[float, float, float, float]
WOOD: Rgba = (0.62, 0.45, 0.30, 1.0)
LIGHT_WOOD: Rgba = (0.80, 0.68, 0.50, 1.0)
STONE: Rgba = (0.78, 0.78, 0.76, 1.0)
WALL: Rgba = (0.90, 0.88, 0.84, 1.0)
FLOOR: Rgba = (0.55, 0.50, 0.45, 1.0)
STEEL: Rgba = (0.70, 0.72, 0.75, 1.0)
CERAMIC: Rgba = (0.95, 0.95, 0.97, 1.0)


@dataclass(frozen=True)
class Surface:
    """A horizontal rectangle objects can stand on: its centre frame (z on the surface) in the
    body frame and its half extents (m) along that frame's x and y."""

    name: str
    T_body_surface: np.ndarray
    half_extents: tuple[float, float]


@dataclass(frozen=True)
class Kind:
    """How to build one kind of body. ``build(params) -> shapes``; defaults document every param;
    ``surfaces(params)`` lists where other objects may be placed on it."""

    name: str
    build: Callable[[dict[str, Any]], list[Shape]]
    defaults: dict[str, Any]
    category: str
    friction: float
    surfaces: Callable[[dict[str, Any]], list[Surface]] | None = None


KINDS: dict[str, Kind] = {}


def register_kind(name: str, category: str, friction: float = 0.8,
                  surfaces: Callable[[dict[str, Any]], list[Surface]] | None = None, **defaults: Any):
    """Decorator registering a shape builder under ``name`` with its parameter defaults.

    ``mass`` is a parameter of every kind (0 for static bodies)."""

    def wrap(fn: Callable[[dict[str, Any]], list[Shape]]) -> Callable[[dict[str, Any]], list[Shape]]:
        defaults.setdefault("mass", 0.0)
        KINDS[name] = Kind(name, fn, dict(defaults), category, friction, surfaces)
        return fn

    return wrap


def body_surfaces(body: BodySpec) -> dict[str, Surface]:
    """The named placement surfaces of a body (empty for kinds that have none)."""
    k = KINDS[body.kind]
    return {s.name: s for s in k.surfaces(body.params)} if k.surfaces else {}


def _top(p: dict[str, Any], margin: float = 0.03) -> list[Surface]:
    lx, ly = p["size"][0], p["size"][1]
    return [Surface("top", T_from_xyz_rpy((0.0, 0.0, p["height"])), (lx / 2 - margin, ly / 2 - margin))]


def build_body(name: str, kind: str, T_world_body: np.ndarray, params: dict[str, Any] | None = None,
               file: str | Path = "<scene>", field_name: str = "body") -> BodySpec:
    """Build a body of ``kind``; unknown kinds or parameters are :class:`SpecError` naming the field."""
    if kind not in KINDS:
        raise SpecError(file, f"{field_name}.kind", str(UnknownNameError("object kind", kind, KINDS)))
    k = KINDS[kind]
    params = dict(params or {})
    unknown = set(params) - set(k.defaults)
    if unknown:
        raise SpecError(file, f"{field_name}.params.{sorted(unknown)[0]}",
                        f"unknown parameter of kind '{kind}'; it takes {', '.join(sorted(k.defaults))}")
    merged = {**k.defaults, **params}
    for key, value in merged.items():
        default = k.defaults[key]
        ok = (isinstance(value, (int, float)) and not isinstance(value, bool)) if isinstance(default, (int, float)) \
            else (isinstance(value, (list, tuple)) and len(value) == len(default))
        if not ok:
            raise SpecError(file, f"{field_name}.params.{key}", f"expected a value like {default!r}, got {value!r}")
    return BodySpec(name=name, kind=kind, shapes=tuple(k.build(merged)), T_world_body=np.array(T_world_body, float),
                    mass=float(merged["mass"]), friction=k.friction, category=k.category, params=merged)


def box(size, xyz, rgba: Rgba, rpy=(0.0, 0.0, 0.0), collide: bool = True) -> Shape:
    return Shape("box", tuple(float(s) for s in size), T_from_xyz_rpy(xyz, rpy), rgba, collide)


def cylinder(radius: float, length: float, xyz, rgba: Rgba, rpy=(0.0, 0.0, 0.0)) -> Shape:
    return Shape("cylinder", (float(radius), float(length)), T_from_xyz_rpy(xyz, rpy), rgba)


def ring(radius: float, height: float, wall: float, z0: float, rgba: Rgba, segments: int) -> list[Shape]:
    """A thin cylindrical wall from ``z0`` to ``z0 + height`` made of ``segments`` boxes."""
    chord = 2 * (radius + wall / 2) * math.tan(math.pi / segments) + 0.002
    out = []
    for i in range(segments):
        a = 2 * math.pi * i / segments
        r = radius + wall / 2
        out.append(box((wall, chord, height), (r * math.cos(a), r * math.sin(a), z0 + height / 2), rgba, (0, 0, a)))
    return out


def legs(lx: float, ly: float, height: float, thick: float, rgba: Rgba, inset: float = 0.05) -> list[Shape]:
    return [box((thick, thick, height), (sx * (lx / 2 - inset), sy * (ly / 2 - inset), height / 2), rgba)
            for sx in (-1, 1) for sy in (-1, 1)]


# --- structure and furniture (static) -------------------------------------------------------

@register_kind("floor", "structure", friction=0.9, size=[12.0, 12.0])
def _floor(p):
    return [box((p["size"][0], p["size"][1], 0.02), (0, 0, -0.01), FLOOR)]


@register_kind("wall", "structure", size=[4.0, 0.1, 2.5])
def _wall(p):
    return [box(p["size"], (0, 0, p["size"][2] / 2), WALL)]


@register_kind("table", "furniture", surfaces=_top, size=[1.2, 0.8], height=0.75, top=0.04)
def _table(p):
    lx, ly = p["size"]
    h, t = p["height"], p["top"]
    return [box((lx, ly, t), (0, 0, h - t / 2), LIGHT_WOOD)] + legs(lx, ly, h - t, 0.05, WOOD)


@register_kind("counter", "furniture", surfaces=_top, size=[1.6, 0.6], height=0.9, top=0.04)
def _counter(p):
    """A solid cabinet with a stone top (kitchen countertop, bar counter)."""
    lx, ly = p["size"]
    h, t = p["height"], p["top"]
    return [box((lx - 0.04, ly - 0.06, h - t), (0.0, -0.01, (h - t) / 2), WOOD),
            box((lx, ly, t), (0, 0, h - t / 2), STONE)]


def _sink_surfaces(p: dict[str, Any]) -> list[Surface]:
    bx, by, depth = p["basin"]
    return [Surface("basin", T_from_xyz_rpy((0.0, 0.0, p["height"] - depth)), (bx / 2 - 0.02, by / 2 - 0.02))]


@register_kind("sink", "furniture", surfaces=_sink_surfaces, size=[1.0, 0.6], height=0.9, basin=[0.45, 0.36, 0.22])
def _sink(p):
    """A cabinet whose top has a rectangular basin; the basin floor is at height - basin depth."""
    lx, ly = p["size"]
    bx, by, depth = p["basin"]
    floor_z = p["height"] - depth
    shapes = [box((lx - 0.04, ly - 0.06, floor_z - 0.02), (0, -0.01, (floor_z - 0.02) / 2), WOOD),
              box((bx, by, 0.02), (0, 0, floor_z - 0.01), STEEL)]
    # Four rim blocks around the basin, full depth of the basin.
    rim_h = depth
    zc = floor_z + rim_h / 2
    shapes += [box(((lx - bx) / 2, ly, rim_h), (sx * (lx + bx) / 4, 0, zc), STONE) for sx in (-1, 1)]
    shapes += [box((bx, (ly - by) / 2, rim_h), (0, sy * (ly + by) / 4, zc), STONE) for sy in (-1, 1)]
    return shapes


def _shelf_board_z(p: dict[str, Any]) -> list[float]:
    """Height (m) of the centre of each board, lowest at 0.1 m, top one flush with the top."""
    lz, n, t = p["size"][2], int(p["boards"]), p["board"]
    return [min(0.1 + i * (lz - 0.1) / max(n - 1, 1), lz - t / 2) for i in range(n)]


def _shelf_surfaces(p: dict[str, Any]) -> list[Surface]:
    lx, ly, _ = p["size"]
    t = p["board"]
    return [Surface(f"board{i}", T_from_xyz_rpy((0.0, -t / 2, z + t / 2)), (lx / 2 - t - 0.03, (ly - t) / 2 - 0.03))
            for i, z in enumerate(_shelf_board_z(p))]


@register_kind("shelf", "furniture", surfaces=_shelf_surfaces, size=[0.9, 0.4, 1.6], boards=4, board=0.03)
def _shelf(p):
    """Open shelf (open towards -y): two side panels, a back panel and ``boards`` boards."""
    lx, ly, lz = p["size"]
    t = p["board"]
    shapes = [box((t, ly, lz), (sx * (lx / 2 - t / 2), 0, lz / 2), WOOD) for sx in (-1, 1)]
    shapes.append(box((lx, t, lz), (0, ly / 2 - t / 2, lz / 2), WOOD))
    shapes += [box((lx - 2 * t, ly - t, t), (0, -t / 2, z), LIGHT_WOOD) for z in _shelf_board_z(p)]
    return shapes


# --- task objects (dynamic) -----------------------------------------------------------------

@register_kind("cup", "object", friction=1.0, radius=0.035, height=0.10, wall=0.006, mass=0.15, segments=10)
def _cup(p):
    r, h, w = p["radius"], p["height"], p["wall"]
    red: Rgba = (0.80, 0.20, 0.18, 1.0)
    return [cylinder(r + w, w, (0, 0, w / 2), red)] + ring(r, h - w, w, w, red, int(p["segments"])) + [
        box((0.03, 0.012, 0.05), (-(r + w + 0.013), 0, h * 0.55), red)]


@register_kind("teacup", "object", friction=1.0, radius=0.04, height=0.07, wall=0.006, mass=0.12, segments=10)
def _teacup(p):
    r, h, w = p["radius"], p["height"], p["wall"]
    blue: Rgba = (0.25, 0.45, 0.80, 1.0)
    return [cylinder(r * 0.7, w, (0, 0, w / 2), blue)] + ring(r, h - w, w, w, blue, int(p["segments"])) + [
        box((0.03, 0.01, 0.035), (-(r + w + 0.013), 0, h * 0.55), blue)]


@register_kind("plate", "object", friction=0.9, radius=0.115, rim=0.022, rim_height=0.03, thickness=0.008,
               foot_radius=0.06, foot_height=0.025, mass=0.3, segments=16)
def _plate(p):
    """A plate on a foot ring with a low vertical rim that a gripper pinches from above.

    Identical plates stack foot-on-base: ``foot_height + thickness > rim_height`` keeps the upper
    plate's rim clear of the lower one's."""
    fh, t, rh, rim = p["foot_height"], p["thickness"], p["rim_height"], p["rim"]
    inner = p["radius"] - rim / 2
    # Contacts between plates are box-on-box: the foot is a ring of boxes and the base disk collides
    # as its inscribed square (the disk itself is drawn only). With cylinders, PyBullet lets a plate
    # sink ~8 mm into the one below and a stack of three slides apart within a second.
    foot = ring(p["foot_radius"] - 0.01, fh, 0.01, 0.0, CERAMIC, 8)
    side = inner * math.sqrt(2.0)
    base = [Shape("cylinder", (inner, t), T_from_xyz_rpy((0, 0, fh + t / 2)), CERAMIC, collide=False),
            box((side, side, t), (0, 0, fh + t / 2), CERAMIC)]
    return foot + base + ring(inner, rh, rim / 2, fh, CERAMIC, int(p["segments"]))


@register_kind("frying_pan", "object", friction=0.9, radius=0.12, depth=0.045, wall=0.006, handle=0.18, mass=0.8,
               segments=14)
def _frying_pan(p):
    r, d, w = p["radius"], p["depth"], p["wall"]
    black: Rgba = (0.15, 0.15, 0.16, 1.0)
    hl = p["handle"]
    return [cylinder(r + w, w, (0, 0, w / 2), black)] + ring(r, d - w, w, w, black, int(p["segments"])) + [
        box((hl, 0.03, 0.02), (r + w + hl / 2 - 0.005, 0, d * 0.7), WOOD)]


@register_kind("brush", "object", friction=1.0, length=0.16, width=0.035, mass=0.1)
def _brush(p):
    green: Rgba = (0.20, 0.60, 0.30, 1.0)
    L, W = p["length"], p["width"]
    return [box((0.07, 0.05, 0.025), (L / 2 - 0.035, 0, 0.0125), (0.9, 0.85, 0.5, 1.0)),
            box((L, W, 0.02), (0, 0, 0.035), green)]


# --- obstacles and clutter (D2) -------------------------------------------------------------

@register_kind("box", "obstacle", size=[0.4, 0.3, 0.3], mass=2.0)
def _box(p):
    return [box(p["size"], (0, 0, p["size"][2] / 2), (0.72, 0.58, 0.38, 1.0))]


@register_kind("chair", "obstacle", seat=[0.45, 0.45], height=0.45, back=0.45, mass=5.0)
def _chair(p):
    sx, sy = p["seat"]
    h = p["height"]
    return [box((sx, sy, 0.04), (0, 0, h - 0.02), WOOD), box((0.04, sy, p["back"]), (-sx / 2 + 0.02, 0, h + p["back"] / 2), WOOD)] \
        + legs(sx, sy, h - 0.04, 0.04, WOOD, inset=0.03)


@register_kind("plant_pot", "obstacle", radius=0.15, height=0.35, foliage=0.25, mass=4.0)
def _plant_pot(p):
    r, h = p["radius"], p["height"]
    return [cylinder(r, h, (0, 0, h / 2), (0.65, 0.35, 0.22, 1.0)),
            Shape("sphere", (p["foliage"],), T_from_xyz_rpy((0, 0, h + p["foliage"] * 0.8)), (0.2, 0.55, 0.2, 1.0))]


@register_kind("bin", "obstacle", radius=0.16, height=0.45, wall=0.01, mass=1.5, segments=12)
def _bin(p):
    grey: Rgba = (0.4, 0.42, 0.45, 1.0)
    return [cylinder(p["radius"] + p["wall"], 0.01, (0, 0, 0.005), grey)] + ring(
        p["radius"], p["height"] - 0.01, p["wall"], 0.01, grey, int(p["segments"]))


@register_kind("bottle", "obstacle", radius=0.035, height=0.25, mass=0.4)
def _bottle(p):
    r, h = p["radius"], p["height"]
    glass: Rgba = (0.3, 0.6, 0.45, 1.0)
    return [cylinder(r, h * 0.7, (0, 0, h * 0.35), glass), cylinder(r * 0.4, h * 0.3, (0, 0, h * 0.85), glass)]


@register_kind("book", "obstacle", size=[0.22, 0.16, 0.04], mass=0.5)
def _book(p):
    return [box(p["size"], (0, 0, p["size"][2] / 2), (0.55, 0.15, 0.2, 1.0))]
