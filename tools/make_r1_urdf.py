"""Generate ``momagen/robots/r1/r1.urdf``, the Galaxea-R1-class robot shipped with momagen.

The URDF is committed; this script is how it was authored, so that a change of proportions is
one edit here instead of many in XML. Run ``python tools/make_r1_urdf.py`` and commit both.

Frames: world z up. The holonomic base is modelled as two prismatic joints (world x, world y)
and a revolute yaw joint, so that one fixed-base model serves the simulator (position-controlled
base) and the kinematics (the base pose is simply three joint values).
Every length is in metres, every angle in radians, masses in kg.

Collision geometry is boxes, cylinders and spheres only (a capsule is a cylinder with two
spheres), which pybullet, pinocchio and python-fcl all read the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

OUT = Path(__file__).resolve().parents[1] / "momagen" / "robots" / "r1" / "r1.urdf"

# Colours (rgba) used by the visuals.
WHITE = (0.92, 0.92, 0.94, 1.0)
GREY = (0.35, 0.36, 0.40, 1.0)
DARK = (0.12, 0.12, 0.14, 1.0)
ACCENT = (0.10, 0.45, 0.85, 1.0)

# Proportions.
BASE_SIZE = (0.55, 0.50, 0.22)  # footprint x, y and body height
BASE_CLEARANCE = 0.06  # bottom of the body above the floor
TORSO_MOUNT = (-0.05, 0.0, BASE_CLEARANCE + BASE_SIZE[2])
LEG_LEN = 0.42  # torso link1 and link2
WAIST_LEN = 0.08
CHEST = (0.20, 0.34, 0.34)  # depth, width, height of torso link4
SHOULDER = (0.0, 0.23, 0.26)  # on the chest, y mirrored for the right arm
UPPER_ARM = 0.28
FOREARM = 0.25
ARM_RADIUS = 0.04
PALM_LEN = 0.05
FINGER = (0.075, 0.012, 0.026)  # length, thickness, height
FINGER_TRAVEL = 0.05  # per finger, so the jaw opens to 0.10 m
TCP_OFFSET = PALM_LEN + 0.055  # wrist centre to the tool centre point between the fingertips
EYES = (0.11, 0.0, 0.36, -0.35)  # x, y, z on the chest and pitch (negative looks down)


@dataclass
class Geom:
    kind: str  # box | cylinder | sphere
    size: tuple[float, ...]  # box: xyz; cylinder: radius, length; sphere: radius
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rgba: tuple[float, float, float, float] = WHITE


@dataclass
class Link:
    name: str
    mass: float
    visuals: list[Geom] = field(default_factory=list)
    collisions: list[Geom] = field(default_factory=list)
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass
class Joint:
    name: str
    kind: str  # revolute | prismatic | fixed
    parent: str
    child: str
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    lower: float = 0.0
    upper: float = 0.0
    velocity: float = 1.0
    effort: float = 100.0


def capsule(radius: float, length: float, axis: str, start: float, rgba=WHITE) -> list[Geom]:
    """A capsule along ``axis`` ("x" or "z") from ``start`` to ``start + length``."""
    mid = start + length / 2.0
    if axis == "x":
        xyz0, xyz1, xyzm, rpy = (start, 0, 0), (start + length, 0, 0), (mid, 0, 0), (0, math.pi / 2, 0)
    else:
        xyz0, xyz1, xyzm, rpy = (0, 0, start), (0, 0, start + length), (0, 0, mid), (0, 0, 0)
    return [
        Geom("cylinder", (radius, length), xyzm, rpy, rgba),
        Geom("sphere", (radius,), xyz0, rgba=rgba),
        Geom("sphere", (radius,), xyz1, rgba=rgba),
    ]


def build() -> tuple[list[Link], list[Joint]]:
    links: list[Link] = [Link("world", 0.0), Link("base_x_link", 1.0), Link("base_y_link", 1.0)]
    joints: list[Joint] = [
        Joint("base_x_joint", "prismatic", "world", "base_x_link", axis=(1, 0, 0),
              lower=-50.0, upper=50.0, velocity=0.6, effort=5000.0),
        Joint("base_y_joint", "prismatic", "base_x_link", "base_y_link", axis=(0, 1, 0),
              lower=-50.0, upper=50.0, velocity=0.6, effort=5000.0),
        Joint("base_yaw_joint", "revolute", "base_y_link", "base_link", axis=(0, 0, 1),
              lower=-100.0, upper=100.0, velocity=1.2, effort=5000.0),
    ]

    bx, by, bz = BASE_SIZE
    body_z = BASE_CLEARANCE + bz / 2.0
    base = Link("base_link", 40.0, com=(0, 0, body_z))
    base.collisions.append(Geom("box", BASE_SIZE, (0, 0, body_z)))
    base.visuals.append(Geom("box", (bx, by, bz), (0, 0, body_z), rgba=WHITE))
    base.visuals.append(Geom("box", (bx * 0.6, by * 0.8, 0.01), (0.0, 0, BASE_CLEARANCE + bz + 0.005), rgba=GREY))
    for k in range(3):  # three omni wheels, visual only
        a = 2 * math.pi * k / 3
        base.visuals.append(Geom("cylinder", (0.06, 0.04), (0.2 * math.cos(a), 0.2 * math.sin(a), 0.06),
                                 (math.pi / 2, 0, a + math.pi / 2), DARK))
    links.append(base)

    # Torso: knee, hip and waist pitch, then a yaw joint under the chest.
    leg1 = Link("torso_link1", 6.0, com=(0, 0, LEG_LEN / 2))
    leg1.collisions += capsule(0.07, LEG_LEN, "z", 0.0)
    leg1.visuals += capsule(0.07, LEG_LEN, "z", 0.0, GREY)
    leg2 = Link("torso_link2", 6.0, com=(0, 0, LEG_LEN / 2))
    leg2.collisions += capsule(0.07, LEG_LEN, "z", 0.0)
    leg2.visuals += capsule(0.07, LEG_LEN, "z", 0.0, WHITE)
    waist = Link("torso_link3", 3.0, com=(0, 0, WAIST_LEN / 2))
    waist.collisions.append(Geom("cylinder", (0.09, WAIST_LEN), (0, 0, WAIST_LEN / 2)))
    waist.visuals.append(Geom("cylinder", (0.09, WAIST_LEN), (0, 0, WAIST_LEN / 2), rgba=GREY))
    cd, cw, ch = CHEST
    chest = Link("torso_link4", 8.0, com=(0, 0, ch / 2))
    chest.collisions.append(Geom("box", CHEST, (0, 0, ch / 2)))
    chest.visuals.append(Geom("box", CHEST, (0, 0, ch / 2), rgba=WHITE))
    chest.visuals.append(Geom("box", (0.01, cw * 0.7, 0.06), (cd / 2 + 0.005, 0, ch - 0.02), rgba=DARK))
    chest.visuals.append(Geom("box", (0.012, 0.12, 0.03), (cd / 2 + 0.006, 0, ch * 0.45), rgba=ACCENT))
    links += [leg1, leg2, waist, chest]
    joints += [
        Joint("torso_joint1", "revolute", "base_link", "torso_link1", TORSO_MOUNT, axis=(0, 1, 0),
              lower=-0.2, upper=1.25, velocity=0.8, effort=800.0),
        Joint("torso_joint2", "revolute", "torso_link1", "torso_link2", (0, 0, LEG_LEN), axis=(0, 1, 0),
              lower=-2.5, upper=0.3, velocity=0.8, effort=800.0),
        Joint("torso_joint3", "revolute", "torso_link2", "torso_link3", (0, 0, LEG_LEN), axis=(0, 1, 0),
              lower=-1.0, upper=1.6, velocity=0.8, effort=600.0),
        Joint("torso_joint4", "revolute", "torso_link3", "torso_link4", (0, 0, WAIST_LEN), axis=(0, 0, 1),
              lower=-1.6, upper=1.6, velocity=1.0, effort=400.0),
    ]

    ex, ey, ez, epitch = EYES
    links.append(Link("eyes_camera_link", 0.05, visuals=[Geom("box", (0.03, 0.10, 0.03), rgba=DARK)]))
    joints.append(Joint("eyes_camera_joint", "fixed", "torso_link4", "eyes_camera_link", (ex, ey, ez),
                        (0.0, -epitch, 0.0)))

    for side, sign in (("left", 1.0), ("right", -1.0)):
        links_side, joints_side = build_arm(side, sign)
        links += links_side
        joints += joints_side
    return links, joints


def build_arm(side: str, sign: float) -> tuple[list[Link], list[Joint]]:
    p = f"{side}_arm"
    sx, sy, sz = SHOULDER
    shoulder = Link(f"{p}_link1", 1.2, collisions=[Geom("sphere", (0.055,))],
                    visuals=[Geom("sphere", (0.055,), rgba=GREY)])
    yaw = Link(f"{p}_link2", 1.5, com=(UPPER_ARM / 2, 0, 0))
    yaw.collisions += capsule(ARM_RADIUS, UPPER_ARM - 0.06, "x", 0.03)
    yaw.visuals += capsule(ARM_RADIUS, UPPER_ARM - 0.06, "x", 0.03, WHITE)
    fore = Link(f"{p}_link3", 1.0, com=(FOREARM / 2, 0, 0))
    fore.collisions += capsule(0.035, FOREARM - 0.05, "x", 0.025)
    fore.visuals += capsule(0.035, FOREARM - 0.05, "x", 0.025, WHITE)
    fore.visuals.append(Geom("sphere", (0.045,), rgba=GREY))  # elbow housing
    wrist1 = Link(f"{p}_link4", 0.4, visuals=[Geom("cylinder", (0.032, 0.04), rpy=(0, math.pi / 2, 0), rgba=GREY)])
    wrist2 = Link(f"{p}_link5", 0.3, collisions=[Geom("sphere", (0.035,))],
                  visuals=[Geom("sphere", (0.035,), rgba=GREY)])
    links = [shoulder, yaw, fore, wrist1, wrist2]
    arm_joints = [
        # name, parent, child, xyz, axis, lower, upper, velocity, effort
        ("joint1", "torso_link4", "link1", (sx, sign * sy, sz), (0, 1, 0), -2.9, 2.0, 2.0, 80.0),
        ("joint2", "link1", "link2", (0, 0, 0), (0, 0, 1), -1.45, 1.45, 2.0, 80.0),
        ("joint3", "link2", "link3", (UPPER_ARM, 0, 0), (0, 1, 0), -2.7, 0.05, 2.2, 60.0),
        ("joint4", "link3", "link4", (FOREARM, 0, 0), (1, 0, 0), -3.0, 3.0, 3.0, 20.0),
        ("joint5", "link4", "link5", (0, 0, 0), (0, 1, 0), -1.65, 1.65, 3.0, 20.0),
        ("joint6", "link5", "gripper_link", (0, 0, 0), (0, 0, 1), -1.65, 1.65, 3.0, 20.0),
    ]
    joints = []
    for name, parent, child, xyz, axis, lo, hi, vel, eff in arm_joints:
        parent_name = parent if parent == "torso_link4" else f"{p}_{parent}"
        child_name = f"{side}_{child}" if child == "gripper_link" else f"{p}_{child}"
        joints.append(Joint(f"{p}_{name}", "revolute", parent_name, child_name, xyz, axis=axis,
                            lower=lo, upper=hi, velocity=vel, effort=eff))

    g = f"{side}_gripper"
    fl, ft, fh = FINGER
    palm = Link(f"{side}_gripper_link", 0.5, com=(PALM_LEN / 2, 0, 0))
    palm.collisions.append(Geom("box", (PALM_LEN - 0.01, 0.13, 0.05), (PALM_LEN / 2 + 0.005, 0, 0)))
    palm.visuals.append(Geom("box", (PALM_LEN - 0.01, 0.13, 0.05), (PALM_LEN / 2 + 0.005, 0, 0), rgba=DARK))
    links.append(palm)
    for k, fsign in ((1, 1.0), (2, -1.0)):
        finger = Link(f"{g}_finger_link{k}", 0.05, com=(fl / 2, fsign * ft / 2, 0))
        box = Geom("box", FINGER, (fl / 2, fsign * ft / 2, 0), rgba=GREY)
        finger.collisions.append(box)
        finger.visuals.append(box)
        links.append(finger)
        joints.append(Joint(f"{g}_finger_joint{k}", "prismatic", f"{side}_gripper_link", f"{g}_finger_link{k}",
                            (PALM_LEN, 0, 0), axis=(0, fsign, 0), lower=0.0, upper=FINGER_TRAVEL,
                            velocity=0.12, effort=60.0))
    links.append(Link(f"{side}_eef_link", 0.01))
    joints.append(Joint(f"{side}_eef_joint", "fixed", f"{side}_gripper_link", f"{side}_eef_link", (TCP_OFFSET, 0, 0)))
    links.append(Link(f"{side}_wrist_camera_link", 0.02, visuals=[Geom("box", (0.02, 0.05, 0.02), rgba=DARK)]))
    joints.append(Joint(f"{side}_wrist_camera_joint", "fixed", f"{side}_gripper_link", f"{side}_wrist_camera_link",
                        (0.02, 0.0, 0.045), (0.0, 0.35, 0.0)))
    return links, joints


def fmt(v: tuple[float, ...]) -> str:
    return " ".join(f"{x:.6g}" for x in v)


def geom_xml(g: Geom, tag: str, index: int, link: str) -> str:
    if g.kind == "box":
        shape = f'<box size="{fmt(g.size)}"/>'
    elif g.kind == "cylinder":
        shape = f'<cylinder radius="{g.size[0]:.6g}" length="{g.size[1]:.6g}"/>'
    else:
        shape = f'<sphere radius="{g.size[0]:.6g}"/>'
    material = ""
    if tag == "visual":
        material = f'<material name="{link}_mat{index}"><color rgba="{fmt(g.rgba)}"/></material>'
    return (f'    <{tag} name="{link}_{tag}{index}"><origin xyz="{fmt(g.xyz)}" rpy="{fmt(g.rpy)}"/>'
            f"<geometry>{shape}</geometry>{material}</{tag}>")


def inertia_xml(link: Link) -> str:
    if link.mass <= 0.0:
        return ""
    # A solid-sphere-like inertia of radius 0.1 m scaled by mass: the controllers are position
    # based, so only a plausible, well-conditioned inertia matters.
    i = max(link.mass * 0.004, 1e-5)
    return (f'    <inertial><origin xyz="{fmt(link.com)}"/><mass value="{link.mass:.6g}"/>'
            f'<inertia ixx="{i:.6g}" iyy="{i:.6g}" izz="{i:.6g}" ixy="0" ixz="0" iyz="0"/></inertial>')


def to_xml(links: list[Link], joints: list[Joint]) -> str:
    out = ['<?xml version="1.0"?>', "<!-- Generated by tools/make_r1_urdf.py: edit that, not this. -->",
           '<robot name="r1">']
    for link in links:
        out.append(f'  <link name="{link.name}">')
        if inertia := inertia_xml(link):
            out.append(inertia)
        out += [geom_xml(g, "visual", i, link.name) for i, g in enumerate(link.visuals)]
        out += [geom_xml(g, "collision", i, link.name) for i, g in enumerate(link.collisions)]
        out.append("  </link>")
    for j in joints:
        out.append(f'  <joint name="{j.name}" type="{j.kind}">')
        out.append(f'    <parent link="{j.parent}"/><child link="{j.child}"/>')
        out.append(f'    <origin xyz="{fmt(j.xyz)}" rpy="{fmt(j.rpy)}"/>')
        if j.kind != "fixed":
            out.append(f'    <axis xyz="{fmt(j.axis)}"/>')
            out.append(f'    <limit lower="{j.lower:.6g}" upper="{j.upper:.6g}" velocity="{j.velocity:.6g}"'
                       f' effort="{j.effort:.6g}"/>')
            out.append('    <dynamics damping="0.0" friction="0.0"/>')
        out.append("  </joint>")
    out.append("</robot>")
    return "\n".join(out) + "\n"


def main() -> None:
    links, joints = build()
    OUT.write_text(to_xml(links, joints))
    print(f"wrote {OUT} ({len(links)} links, {len(joints)} joints)")


if __name__ == "__main__":
    main()
