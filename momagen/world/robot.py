"""A robot is data: a URDF plus a small typed spec (``robot.yaml``) that names its parts.

Everything outside a robot's own folder reads the robot through :class:`RobotSpec`: which joints
form the base, torso, arms and grippers, where the end effectors and cameras are, the keyframes,
the 21-D action layout. The spec is validated against its URDF when it is loaded, so that a typo
is reported once, at the edge, naming the file and the field.

Robots shipped with momagen live in ``momagen/robots/<name>/``; :func:`load_robot` takes either
such a name or a path to a ``robot.yaml``.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from momagen.errors import SpecError, UnknownNameError, read_yaml
from momagen.world.bodies import Shape
from momagen.world.geometry import T_from_xyz_rpy

ROBOTS_DIR = Path(__file__).resolve().parents[1] / "robots"
GROUPS = ("base", "torso", "left_arm", "left_gripper", "right_arm", "right_gripper")
SIDES = ("left", "right")


@dataclass(frozen=True)
class UrdfJoint:
    """One movable URDF joint, limits in rad or m (and per second)."""

    name: str
    kind: str
    parent: str
    child: str
    lower: float
    upper: float
    velocity: float
    effort: float
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)  # in the joint frame (URDF's default)
    rotated: bool = False  # whether its origin has a rotation (rpy not all zero)


@dataclass(frozen=True)
class ArmSpec:
    """One arm: its joint group, gripper group, end-effector frame and the links that grasp."""

    side: str
    joints: tuple[str, ...]
    gripper_joints: tuple[str, ...]
    eef_frame: str
    palm_link: str
    finger_links: tuple[str, ...]
    camera: str


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera on a robot frame (+x forward, +y left, +z up). Field of view in degrees."""

    name: str
    frame: str
    width: int
    height: int
    fov_y_deg: float
    near: float
    far: float

    def intrinsics(self, width: int | None = None, height: int | None = None) -> np.ndarray:
        """3x3 pinhole matrix K (pixels) for an image of the given size (square pixels)."""
        w, h = width or self.width, height or self.height
        fy = 0.5 * h / math.tan(math.radians(self.fov_y_deg) / 2.0)
        return np.array([[fy, 0.0, w / 2.0], [0.0, fy, h / 2.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class GripperSpec:
    """Per-finger joint positions (m) for open and closed, and the closing force (N)."""

    open: float
    closed: float
    max_force: float


@dataclass(frozen=True)
class RobotSpec:
    """The typed, validated robot spec. Joint vectors follow :attr:`joint_names` order."""

    name: str
    spec_path: Path
    urdf_path: Path
    joint_groups: dict[str, tuple[str, ...]]
    joints: dict[str, UrdfJoint]
    links: tuple[str, ...]
    base_link: str
    base_footprint_radius: float
    arms: dict[str, ArmSpec]
    gripper: GripperSpec
    cameras: dict[str, CameraSpec]
    head_camera: str
    head_link: str
    keyframes: dict[str, dict[str, tuple[float, ...]]]
    arm_workspace_heading_rad: tuple[float, float]
    action_layout: tuple[tuple[str, int], ...]
    collision_ignore: tuple[tuple[str, str], ...]

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Every controlled joint, in group order (base, torso, left arm, ...)."""
        return tuple(j for g in GROUPS for j in self.joint_groups[g])

    @property
    def action_dim(self) -> int:
        return sum(n for _, n in self.action_layout)

    def action_slices(self) -> dict[str, slice]:
        """Slice of each group in the action vector."""
        out, start = {}, 0
        for group, n in self.action_layout:
            out[group] = slice(start, start + n)
            start += n
        return out

    def group_indices(self, group: str) -> np.ndarray:
        """Indices of a group's joints in :attr:`joint_names`."""
        names = self.joint_names
        return np.array([names.index(j) for j in self.joint_groups[group]], dtype=int)

    def limits(self, joints: tuple[str, ...] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper position limits of ``joints`` (default: all controlled joints)."""
        joints = joints or self.joint_names
        return (np.array([self.joints[j].lower for j in joints]), np.array([self.joints[j].upper for j in joints]))

    def velocity_limits(self, joints: tuple[str, ...] | None = None) -> np.ndarray:
        joints = joints or self.joint_names
        return np.array([self.joints[j].velocity for j in joints])

    def keyframe_q(self, name: str, base_xyyaw: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
        """Full joint vector of keyframe ``name`` (grippers open) with the base at ``base_xyyaw``."""
        if name not in self.keyframes:
            raise UnknownNameError("keyframe", name, self.keyframes)
        frame = self.keyframes[name]
        q = []
        for g in GROUPS:
            if g == "base":
                q += list(base_xyyaw)
            elif g.endswith("gripper"):
                q += [self.gripper.open] * len(self.joint_groups[g])
            else:
                q += list(frame[g])
        return np.array(q, dtype=float)

    def action_from_q(self, q: np.ndarray, gripper_cmd: tuple[float, float] = (-1.0, -1.0)) -> np.ndarray:
        """The action that holds configuration ``q`` with the given (left, right) gripper commands."""
        a = np.zeros(self.action_dim)
        sl = self.action_slices()
        for group, _ in self.action_layout:
            if group.endswith("gripper"):
                a[sl[group]] = gripper_cmd[0 if group.startswith("left") else 1]
            else:
                a[sl[group]] = q[self.group_indices(group)]
        return a


def load_robot(name_or_path: str | Path) -> RobotSpec:
    """Load a robot by registered name (a folder in ``momagen/robots``) or spec path."""
    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        candidate = ROBOTS_DIR / str(name_or_path) / "robot.yaml"
        if not candidate.is_file():
            raise UnknownNameError("robot", str(name_or_path), available_robots())
        path = candidate
    if not path.is_file():
        raise SpecError(path, None, "robot spec file does not exist")
    return _parse_spec(path)


def available_robots() -> list[str]:
    return sorted(p.parent.name for p in ROBOTS_DIR.glob("*/robot.yaml"))


def read_urdf(path: Path) -> tuple[dict[str, UrdfJoint], tuple[str, ...]]:
    """Movable joints and link names of a URDF; errors name the file."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise SpecError(path, None, f"cannot read the URDF ({exc})") from None
    links = tuple(link.get("name", "") for link in root.findall("link"))
    joints: dict[str, UrdfJoint] = {}
    for j in root.findall("joint"):
        kind = j.get("type", "")
        if kind == "fixed":
            continue
        limit = j.find("limit")
        lim = {k: float(limit.get(k, "nan")) for k in ("lower", "upper", "velocity", "effort")} if limit is not None else {}
        axis, origin = j.find("axis"), j.find("origin")
        joints[j.get("name", "")] = UrdfJoint(
            name=j.get("name", ""), kind=kind,
            parent=j.find("parent").get("link", ""), child=j.find("child").get("link", ""),  # type: ignore[union-attr]
            lower=lim.get("lower", -math.pi), upper=lim.get("upper", math.pi),
            velocity=lim.get("velocity", 1.0), effort=lim.get("effort", 100.0),
            axis=tuple(float(v) for v in (axis.get("xyz", "1 0 0") if axis is not None else "1 0 0").split()),  # type: ignore[arg-type]
            rotated=any(float(v) != 0.0 for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()),
        )
    return joints, links


def read_urdf_tree(path: Path) -> tuple[dict[str, str], dict[str, list[str]]]:
    """Of a URDF: each child link's parent link over fixed joints, and each link's collision
    geometry elements that are not primitives (mesh, capsule, ...)."""
    root = ET.parse(path).getroot()
    fixed = {j.find("child").get("link", ""): j.find("parent").get("link", "")  # type: ignore[union-attr]
             for j in root.findall("joint") if j.get("type", "") == "fixed"}
    other = {}
    for link in root.findall("link"):
        kinds = [g.tag for el in link.findall("collision") for g in el.findall("geometry/*")
                 if g.tag not in ("box", "cylinder", "sphere")]
        if kinds:
            other[link.get("name", "")] = kinds
    return fixed, other


def check_groups(path: Path, joints: dict[str, UrdfJoint], groups: dict[str, tuple[str, ...]]) -> None:
    """No joint is in two groups, and the base is the three planar joints in order (a :class:`SpecError`)."""
    seen: dict[str, str] = {}
    for group, names in groups.items():
        for name in names:
            if name in seen:
                raise SpecError(path, f"joint_groups.{group}", f"joint '{name}' is already in joint_groups.{seen[name]}: "
                                                              "a joint belongs to one group")
            seen[name] = group
    expected = (("prismatic", (1.0, 0.0, 0.0)), ("prismatic", (0.0, 1.0, 0.0)), ("revolute", (0.0, 0.0, 1.0)))
    base = groups["base"]
    ok = len(base) == 3 and all(
        joints[n].kind in ((kind,) if kind == "prismatic" else ("revolute", "continuous"))
        and np.allclose(np.asarray(joints[n].axis) / max(np.linalg.norm(joints[n].axis), 1e-12), axis)
        and not joints[n].rotated for n, (kind, axis) in zip(base, expected))
    if ok and not (joints[base[0]].child == joints[base[1]].parent and joints[base[1]].child == joints[base[2]].parent):
        ok = False
    if not ok:
        found = ", ".join(f"{n} ({joints[n].kind}, axis {' '.join(f'{v:g}' for v in joints[n].axis)})" for n in base)
        raise SpecError(path, "joint_groups.base", "must be three joints, each the child of the one before, with no "
                                                   "rotated origin: prismatic along x, prismatic along y, revolute "
                                                   f"about z; got {found}")


def check_urdf_spec(path: Path, urdf_path: Path, joints: dict[str, UrdfJoint], groups: dict[str, tuple[str, ...]],
                    gripper: GripperSpec, camera_frame: str, head_link: str) -> None:
    """The rest of what the README's "Adding a robot" promises (a :class:`SpecError` each): the
    gripper's open and closed positions are within every finger's limits, the head camera rides
    on ``head_link``, and the collision geometry is primitives."""
    for side in SIDES:
        for name in groups[f"{side}_gripper"]:
            j = joints[name]
            for what, value in (("open", gripper.open), ("closed", gripper.closed)):
                if not j.lower - 1e-9 <= value <= j.upper + 1e-9:
                    raise SpecError(path, f"gripper.{what}", f"{value} is outside the limits [{j.lower}, {j.upper}] "
                                                             f"of finger joint '{name}'")
    fixed, non_primitive = read_urdf_tree(urdf_path)
    link = camera_frame
    while link != head_link and link in fixed:
        link = fixed[link]
    if link != head_link:
        raise SpecError(path, "head_link", f"the head camera's frame '{camera_frame}' is not '{head_link}' or fixed "
                                           f"to it: the look-at aims the camera by moving head_link")
    for name, kinds in non_primitive.items():
        raise SpecError(urdf_path, f"link {name} collision", f"{kinds[0]} collision geometry is not supported: "
                                                               "use boxes, cylinders and spheres")


def read_urdf_shapes(path: Path, tag: str = "visual") -> dict[str, list[Shape]]:
    """Primitive shapes of each link (``tag`` "visual" or "collision") as :class:`momagen.world.bodies.Shape`
    in the link frame; meshes are skipped (the robots shipped here have none)."""
    root = ET.parse(path).getroot()
    out: dict[str, list[Shape]] = {}
    for link in root.findall("link"):
        shapes = []
        for el in link.findall(tag):
            origin = el.find("origin")
            xyz = [float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()]
            rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
            color = el.find("material/color")
            rgba = tuple(float(v) for v in color.get("rgba", "").split()) if color is not None else (0.7, 0.7, 0.7, 1.0)
            geom = el.find("geometry")
            for g in list(geom) if geom is not None else []:
                if g.tag == "box":
                    size = tuple(float(v) for v in g.get("size", "").split())
                elif g.tag == "cylinder":
                    size = (float(g.get("radius", 0)), float(g.get("length", 0)))
                elif g.tag == "sphere":
                    size = (float(g.get("radius", 0)),)
                else:
                    continue
                shapes.append(Shape(g.tag, size, T_from_xyz_rpy(xyz, rpy), rgba))  # type: ignore[arg-type]
        out[link.get("name", "")] = shapes
    return out


class _Reader:
    """Typed access to one YAML mapping, raising :class:`SpecError` that names the field."""

    def __init__(self, path: Path, data: Any, prefix: str = "") -> None:
        self.path, self.prefix = path, prefix
        if not isinstance(data, dict):
            raise SpecError(path, prefix or None, f"expected a mapping, got {type(data).__name__}")
        self.data = data

    def field(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def get(self, key: str, kind: type | tuple[type, ...], default: Any = ...) -> Any:
        if key not in self.data:
            if default is ...:
                raise SpecError(self.path, self.field(key), "is required but missing")
            return default
        value = self.data[key]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind):
            names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
            raise SpecError(self.path, self.field(key), f"expected {names}, got {value!r}")
        return value

    def sub(self, key: str) -> _Reader:
        return _Reader(self.path, self.get(key, dict), self.field(key))

    def floats(self, key: str, n: int | None = None) -> tuple[float, ...]:
        value = self.get(key, list)
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value) or (n is not None and len(value) != n):
            raise SpecError(self.path, self.field(key), f"expected a list of {n or 'some'} numbers, got {value!r}")
        return tuple(float(v) for v in value)

    def names(self, key: str, valid: tuple[str, ...] | dict, what: str) -> tuple[str, ...]:
        value = self.get(key, list)
        for v in value:
            if v not in valid:
                raise SpecError(self.path, self.field(key), f"'{v}' is not a {what} of the URDF")
        return tuple(value)

    def name(self, key: str, valid: tuple[str, ...] | dict, what: str) -> str:
        value = self.get(key, str)
        if value not in valid:
            raise SpecError(self.path, self.field(key), f"'{value}' is not a {what} (valid: {', '.join(sorted(valid))})")
        return value

    def unknown_keys(self, allowed: set[str]) -> None:
        extra = set(self.data) - allowed
        if extra:
            raise SpecError(self.path, self.field(sorted(extra)[0]), f"unknown field; expected one of {', '.join(sorted(allowed))}")


def _parse_spec(path: Path) -> RobotSpec:
    r = _Reader(path, read_yaml(path, "robot spec"))
    r.unknown_keys({"name", "urdf", "joint_groups", "base_link", "base_footprint_radius", "arms", "gripper",
                    "cameras", "head_camera", "head_link", "keyframes", "arm_workspace_heading_deg",
                    "action_layout", "collision_ignore"})
    urdf_path = (path.parent / r.get("urdf", str)).resolve()
    if not urdf_path.is_file():
        raise SpecError(path, "urdf", f"URDF file '{urdf_path}' does not exist")
    joints, links = read_urdf(urdf_path)

    groups_r = r.sub("joint_groups")
    groups_r.unknown_keys(set(GROUPS))
    groups = {g: groups_r.names(g, joints, "movable joint") for g in GROUPS}
    check_groups(path, joints, groups)

    arms_r = r.sub("arms")
    arms_r.unknown_keys(set(SIDES))
    cams_r = r.sub("cameras")
    cameras = {}
    for cam in cams_r.data:
        c = cams_r.sub(cam)
        c.unknown_keys({"frame", "width", "height", "fov_y_deg", "near", "far"})
        cameras[cam] = CameraSpec(cam, c.name("frame", links, "link"), c.get("width", int), c.get("height", int),
                                  c.get("fov_y_deg", float), c.get("near", float), c.get("far", float))
    arms = {}
    for side in SIDES:
        a = arms_r.sub(side)
        a.unknown_keys({"joints", "gripper", "eef_frame", "palm_link", "finger_links", "camera"})
        arms[side] = ArmSpec(
            side=side,
            joints=groups[a.name("joints", groups, "joint group")],
            gripper_joints=groups[a.name("gripper", groups, "joint group")],
            eef_frame=a.name("eef_frame", links, "link"),
            palm_link=a.name("palm_link", links, "link"),
            finger_links=a.names("finger_links", links, "link"),
            camera=a.name("camera", cameras, "camera"),
        )
    g = r.sub("gripper")
    gripper = GripperSpec(g.get("open", float), g.get("closed", float), g.get("max_force", float))

    keyframes = {}
    kf_r = r.sub("keyframes")
    for kf in kf_r.data:
        k = kf_r.sub(kf)
        k.unknown_keys({"torso", "left_arm", "right_arm"})
        frame = {grp: k.floats(grp, len(groups[grp])) for grp in ("torso", "left_arm", "right_arm")}
        for grp, values in frame.items():
            for jname, v in zip(groups[grp], values):
                j = joints[jname]
                if not j.lower - 1e-9 <= v <= j.upper + 1e-9:
                    raise SpecError(path, f"keyframes.{kf}.{grp}",
                                    f"{v} is outside the limits [{j.lower}, {j.upper}] of joint '{jname}'")
        keyframes[kf] = frame
    for required in ("canonical", "untucked"):
        if required not in keyframes:
            raise SpecError(path, f"keyframes.{required}", "is required but missing")

    layout_raw = r.get("action_layout", list)
    layout = []
    for i, item in enumerate(layout_raw):
        if not (isinstance(item, list) and len(item) == 2 and item[0] in GROUPS and isinstance(item[1], int)):
            raise SpecError(path, f"action_layout[{i}]", f"expected [group, size] with a group of {', '.join(GROUPS)}, got {item!r}")
        expected = 1 if item[0].endswith("gripper") else len(groups[item[0]])
        if item[1] != expected:
            raise SpecError(path, f"action_layout[{i}]", f"group '{item[0]}' takes {expected} values, not {item[1]}")
        layout.append((item[0], item[1]))
    if sorted(g for g, _ in layout) != sorted(GROUPS):
        raise SpecError(path, "action_layout", f"must list each of {', '.join(GROUPS)} exactly once")

    ignore = []
    for i, pair in enumerate(r.get("collision_ignore", list, [])):
        if not (isinstance(pair, list) and len(pair) == 2 and all(p in links for p in pair)):
            raise SpecError(path, f"collision_ignore[{i}]", f"expected a pair of URDF link names, got {pair!r}")
        ignore.append((pair[0], pair[1]))

    heading = r.floats("arm_workspace_heading_deg", 2)
    head_camera, head_link = r.name("head_camera", cameras, "camera"), r.name("head_link", links, "link")
    check_urdf_spec(path, urdf_path, joints, groups, gripper, cameras[head_camera].frame, head_link)
    return RobotSpec(
        name=r.get("name", str),
        spec_path=path.resolve(),
        urdf_path=urdf_path,
        joint_groups=groups,
        joints=joints,
        links=links,
        base_link=r.name("base_link", links, "link"),
        base_footprint_radius=r.get("base_footprint_radius", float),
        arms=arms,
        gripper=gripper,
        cameras=cameras,
        head_camera=head_camera,
        head_link=head_link,
        keyframes=keyframes,
        arm_workspace_heading_rad=(math.radians(heading[0]), math.radians(heading[1])),
        action_layout=tuple(layout),
        collision_ignore=tuple(ignore),
    )
