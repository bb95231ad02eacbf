"""Tests of momagen.planning.collision on the real robot models and the demo room: agreement with pybullet's
contact queries, self-collision reports, clearance, held bodies, the ACM and the floor (speed: benchmarks/bench_core.py)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pybullet as p
import pytest

from momagen.errors import UnknownNameError
from momagen.planning.collision import CollisionReport, CollisionWorld
from momagen.world.assets import build_body
from momagen.world.geometry import T_from_xyyaw, T_inv, make_T, matrix_to_quat
from momagen.world.robot import RobotSpec, available_robots, load_robot
from momagen.world.scene import SceneSpec, load_scene

DEMO_ROOM = Path(__file__).resolve().parents[1] / "momagen" / "scenes" / "demo_room.yaml"
PENETRATION_M = -1e-4  # both checkers call a pair colliding below this signed distance
GEOM = {"box": p.GEOM_BOX, "cylinder": p.GEOM_CYLINDER, "sphere": p.GEOM_SPHERE}


@pytest.fixture(scope="module", params=available_robots())
def spec(request: pytest.FixtureRequest) -> RobotSpec:
    return load_robot(request.param)


@pytest.fixture(scope="module")
def room() -> SceneSpec:
    return load_scene(DEMO_ROOM)


@pytest.fixture
def world(spec: RobotSpec, room: SceneSpec) -> CollisionWorld:
    return CollisionWorld(spec, room)


@pytest.fixture(scope="module")
def dining() -> SceneSpec:
    """A table with a cup on it (x 0.65..1.45 m, top at 0.75 m) and a wall at x = 3 m."""
    return floor_and(build_body("table", "table", T_from_xyyaw(1.05, 0.0, 0.0), {"size": [0.8, 1.2], "height": 0.75}),
                     build_body("cup", "cup", make_T((0.8, 0.2, 0.75))),
                     build_body("wall", "wall", T_from_xyyaw(3.0, 0.0, math.pi / 2), {"size": [4.0, 0.1, 2.5]}))


def floor_like(body) -> bool:
    tops = [(body.T_world_body @ s.T_body_shape)[2, 3] + s.size[-1] / 2 for s in body.shapes]
    return body.category == "structure" and max(tops) <= 0.01


def random_q(spec: RobotSpec, rng: np.random.Generator, sigma: float = 0.15) -> np.ndarray:
    """A keyframe with joint noise (clipped to the limits) and a base anywhere in the demo room."""
    lo, hi = spec.limits()
    q = spec.keyframe_q(("canonical", "untucked")[rng.integers(2)])
    q[3:] = np.clip(q[3:] + rng.normal(0.0, sigma, len(q) - 3), lo[3:], hi[3:])
    q[spec.group_indices("base")] = rng.uniform([-3.6, -3.1, -math.pi], [3.6, 3.1, math.pi])
    return q


def links_of(spec: RobotSpec, groups: tuple[str, ...]) -> set[str]:
    return {spec.joints[j].child for g in groups for j in spec.joint_groups[g]}


def floor_and(*bodies) -> SceneSpec:
    return SceneSpec((build_body("floor", "floor", np.eye(4), {"size": [10.0, 10.0]}), *bodies))


class PyBulletReference:
    """The robot (smooth cylinders, as in the URDF) and a scene's shapes in a pybullet DIRECT client.

    PyBullet tessellates URDF cylinders into convex hulls unless URDF_USE_IMPLICIT_CYLINDER is set,
    which moves surfaces by ~0.5 mm; the reference must be the URDF's geometry."""

    def __init__(self, spec: RobotSpec, scene: SceneSpec, self_pairs: list[tuple[str, str]]) -> None:
        self.spec, self.cid = spec, p.connect(p.DIRECT)
        self.robot = p.loadURDF(str(spec.urdf_path), useFixedBase=True, flags=p.URDF_USE_IMPLICIT_CYLINDER,
                                physicsClientId=self.cid)
        info = [p.getJointInfo(self.robot, i, physicsClientId=self.cid)
                for i in range(p.getNumJoints(self.robot, physicsClientId=self.cid))]
        self.joint = {j[1].decode(): j[0] for j in info}
        self.link = {j[12].decode(): j[0] for j in info}
        self.pairs = [(self.link[a], self.link[b]) for a, b in self_pairs]
        self.shapes: dict[int, str] = {}  # one multibody per scene shape -> its body's name
        for body in scene.bodies:
            for s in (s for s in body.shapes if s.collide and not floor_like(body)):
                T = body.T_world_body @ s.T_body_shape
                size = ({"halfExtents": [v / 2 for v in s.size]} if s.kind == "box" else {"radius": s.size[0]}
                        if s.kind == "sphere" else {"radius": s.size[0], "height": s.size[1]})
                col = p.createCollisionShape(GEOM[s.kind], physicsClientId=self.cid, **size)
                uid = p.createMultiBody(0.0, col, -1, T[:3, 3].tolist(), matrix_to_quat(T[:3, :3]).tolist(),
                                        physicsClientId=self.cid)
                self.shapes[uid] = body.name

    def set_q(self, q: np.ndarray) -> None:
        for name, value in zip(self.spec.joint_names, q.tolist()):
            p.resetJointState(self.robot, self.joint[name], value, physicsClientId=self.cid)

    def distances(self, q: np.ndarray) -> tuple[float, float]:
        """(self, scene) minimum signed distances within 0 m (1.0 when nothing is that close)."""
        self.set_q(q)
        cid, r = self.cid, self.robot
        d_self = min((c[8] for a, b in self.pairs for c in p.getClosestPoints(r, r, 0.0, a, b, physicsClientId=cid)),
                     default=1.0)
        d_scene = min((c[8] for uid in self.shapes for c in p.getClosestPoints(r, uid, 0.0, physicsClientId=cid)),
                      default=1.0)
        return d_self, d_scene


def checked_self_pairs(spec: RobotSpec, world: CollisionWorld) -> list[tuple[str, str]]:
    geometry = [link for link in spec.links if ET.parse(spec.urdf_path).getroot().find(
        f"link[@name='{link}']/collision") is not None]
    return [(a, b) for i, a in enumerate(geometry) for b in geometry[i + 1:] if not world.is_allowed(a, b)]


def pinocchio_q(model: pin.Model, spec: RobotSpec, q: np.ndarray) -> np.ndarray:
    qp = np.zeros(model.nq)
    for name, value in zip(spec.joint_names, q):
        qp[model.joints[model.getJointId(name)].idx_q] = value
    return qp


def eef_pose(spec: RobotSpec, q: np.ndarray, side: str) -> np.ndarray:
    """T_world_eef by pinocchio, independently of the checker."""
    model = pin.buildModelFromUrdf(str(spec.urdf_path))
    data = model.createData()
    pin.framesForwardKinematics(model, data, pinocchio_q(model, spec, q))
    return data.oMf[model.getFrameId(spec.arms[side].eef_frame)].homogeneous


def lowest_z(spec: RobotSpec, qs: list[np.ndarray]) -> list[float]:
    """Exact lowest point (m) of the robot's collision primitives at each configuration."""
    model = pin.buildModelFromUrdf(str(spec.urdf_path))
    geoms = pin.buildGeomFromUrdf(model, str(spec.urdf_path), pin.COLLISION)
    data, gdata = model.createData(), pin.GeometryData(geoms)
    out = []
    for q in qs:
        pin.updateGeometryPlacements(model, data, geoms, gdata, pinocchio_q(model, spec, q))
        low = math.inf
        for g, M in zip(geoms.geometryObjects, gdata.oMg):
            up, z, shape = M.rotation[2], M.translation[2], g.geometry
            if hasattr(shape, "halfSide"):
                z -= np.abs(up) @ shape.halfSide
            elif hasattr(shape, "halfLength"):
                z -= abs(up[2]) * shape.halfLength + shape.radius * math.sqrt(max(0.0, 1.0 - up[2] ** 2))
            else:
                z -= shape.radius
            low = min(low, z)
        out.append(low)
    return out


# --- agreement with pybullet --------------------------------------------------------------------

def test_agrees_with_pybullet_on_random_configurations(spec: RobotSpec, room: SceneSpec, world: CollisionWorld):
    ref = PyBulletReference(spec, room, checked_self_pairs(spec, world))
    try:
        rng = np.random.default_rng(0)
        n, same_distance, same_bool, colliding = 500, 0, 0, 0
        for _ in range(n):
            q = random_q(spec, rng)
            d_self, d_scene = ref.distances(q)
            pb = min(d_self, d_scene) < PENETRATION_M
            ours = min(world.self_clearance(q), world.clearance(q)) < PENETRATION_M
            report = world.check(q)
            assert world.in_collision(q) == bool(report)
            assert all("floor" not in pair for pair in report.scene_pairs)
            same_distance += pb == ours
            same_bool += pb == world.in_collision(q)
            colliding += pb
        print(f"\npybullet agreement over {n} configurations ({colliding / n:.0%} colliding): "
              f"{same_distance / n:.1%} (signed distances), {same_bool / n:.1%} (in_collision)")
        assert 0.3 <= colliding / n <= 0.6
        assert same_distance / n >= 0.99 and same_bool / n >= 0.99
    finally:
        p.disconnect(ref.cid)


# --- self-collision -----------------------------------------------------------------------------

def test_keyframes_are_collision_free(spec: RobotSpec, room: SceneSpec, world: CollisionWorld):
    alone = CollisionWorld(spec)
    for name in spec.keyframes:
        q = spec.keyframe_q(name, room.robot_base_xyyaw)
        assert alone.check(q) == CollisionReport() and world.check(q) == CollisionReport()
        assert not world.in_collision(q) and world.self_clearance(q) > 0.0


def arm_into_torso(spec: RobotSpec, world: CollisionWorld, side: str) -> tuple[np.ndarray, tuple[str, str]]:
    """Sweep each joint of one arm from 'untucked' until that arm hits the torso; the q and pair."""
    arm = spec.arms[side]
    arm_links = {spec.joints[j].child for j in arm.joints} | {arm.palm_link, *arm.finger_links}
    torso_links = links_of(spec, ("torso",)) | {spec.base_link}
    for j, index in zip(arm.joints, spec.group_indices(f"{side}_arm")):
        for value in np.linspace(spec.joints[j].lower, spec.joints[j].upper, 25):
            q = spec.keyframe_q("untucked")
            q[index] = value
            for a, b in world.check(q).self_pairs:
                if {a, b} & arm_links and {a, b} & torso_links:
                    return q, (a, b)
    raise AssertionError(f"no sweep of the {side} arm reaches the torso")


@pytest.mark.parametrize("side", ["left", "right"])
def test_arm_driven_into_torso_is_reported(spec: RobotSpec, world: CollisionWorld, side: str):
    q, (a, b) = arm_into_torso(spec, world, side)
    assert world.in_collision(q) and world.self_clearance(q) < 0.0
    report = world.check(q)
    assert report.involves(a, b) and report.involves(b, a) and not report.scene_pairs


def test_reports_are_symmetric(spec: RobotSpec, world: CollisionWorld):
    rng = np.random.default_rng(1)
    seen = 0
    for _ in range(60):
        q = random_q(spec, rng, sigma=0.4)
        report = world.check(q)
        pairs = report.self_pairs
        assert len(set(map(frozenset, pairs))) == len(pairs) and all(a < b for a, b in pairs)
        for a, b in pairs[:1]:
            seen += 1
            assert report.involves(b, a) and not world.is_allowed(b, a)
            world.allow(b, a)  # reversed order on purpose
            assert world.is_allowed(a, b) and not world.check(q).involves(a, b)
            world.disallow(a, b)
            assert not world.is_allowed(b, a) and world.check(q) == report
    assert seen > 10


# --- clearance ------------------------------------------------------------------------------------

def test_clearance_shrinks_toward_a_wall_then_goes_negative(spec: RobotSpec):
    world = CollisionWorld(spec, floor_and(build_body("wall", "wall", T_from_xyyaw(3.0, 0.0, math.pi / 2),
                                                      {"size": [4.0, 0.1, 2.5]})))
    xs = np.linspace(1.0, 3.0, 41)
    clearance = [world.clearance(spec.keyframe_q("canonical", (x, 0.0, 0.0))) for x in xs]
    assert all(b < a for a, b in zip(clearance, clearance[1:]))
    assert clearance[0] > 0.5 and clearance[-1] < 0.0
    for x, c in zip(xs, clearance):
        assert world.in_collision(spec.keyframe_q("canonical", (x, 0.0, 0.0))) == (c <= 0.0)


def test_clearance_is_the_gap_to_a_low_step(spec: RobotSpec):
    """A 15 cm step ahead is nearest to the base's collision box: the clearance is the gap to it."""
    root = ET.parse(spec.urdf_path).getroot()
    box = root.find(f"link[@name='{spec.base_link}']/collision")
    origin = [float(v) for v in box.find("origin").get("xyz").split()]  # type: ignore[union-attr]
    size = [float(v) for v in box.find("geometry/box").get("size").split()]  # type: ignore[union-attr]
    front_m = origin[0] + size[0] / 2
    face_x = 1.4
    world = CollisionWorld(spec, floor_and(build_body("step", "box", T_from_xyyaw(face_x + 0.1, 0.0, 0.0),
                                                      {"size": [0.2, 1.0, 0.15]})))
    for x in (0.0, 0.6, 1.0, 1.1):
        gap = face_x - (x + front_m)
        assert world.clearance(spec.keyframe_q("canonical", (x, 0.0, 0.0))) == pytest.approx(gap, abs=1e-3)


def test_padding_grows_the_scene(spec: RobotSpec):
    scene = floor_and(build_body("wall", "wall", T_from_xyyaw(3.0, 0.0, math.pi / 2), {"size": [4.0, 0.1, 2.5]}))
    plain, padded = CollisionWorld(spec, scene), CollisionWorld(spec, scene, padding_m=0.05)
    q = spec.keyframe_q("canonical", (1.0, 0.0, 0.0))
    x = 1.0 + plain.clearance(q) - 0.03  # 3 cm from the wall
    q = spec.keyframe_q("canonical", (x, 0.0, 0.0))
    assert not plain.in_collision(q) and padded.in_collision(q)
    assert padded.clearance(q) == pytest.approx(plain.clearance(q) - 0.05, abs=1e-6)
    assert padded.check(q).scene_pairs and not padded.check(q).self_pairs


# --- held bodies ----------------------------------------------------------------------------------

def test_held_body_moves_with_the_eef_and_detach_puts_it_back(spec: RobotSpec, dining: SceneSpec):
    world, side = CollisionWorld(spec, dining), "right"
    q_far = spec.keyframe_q("untucked", (-1.0, 0.0, 0.0))
    T_world_eef = eef_pose(spec, q_far, side)
    T_world_cup = make_T((T_world_eef[0, 3], T_world_eef[1, 3], 0.70))  # upright, 5 cm under the table top
    T_eef_cup = T_inv(T_world_eef) @ T_world_cup
    world.attach(side, "cup", T_eef_cup)
    assert world.attached[side][0] == "cup" and np.allclose(world.attached[side][1], T_eef_cup)
    assert not world.in_collision(q_far)
    # Driving toward the table sweeps the held cup into its top; the robot alone stays clear.
    hits = []
    for x in np.linspace(-1.0, 0.4, 15):
        q = spec.keyframe_q("untucked", (x, 0.0, 0.0))
        report = world.check(q)
        assert not report.scene_pairs and not report.self_pairs
        hits.append(report.attached_pairs == (("cup", "table"),))
        assert world.in_collision(q) == hits[-1]
    assert not hits[0] and hits[-1]
    assert not CollisionWorld(spec, dining).in_collision(q)
    # Released at q_far, the cup stays where the hand left it, as if it had been placed there.
    T_world_body = world.detach(side, q_far)
    assert world.attached == {} and np.allclose(T_world_body, T_world_cup, atol=1e-9)
    assert np.allclose(world.body("cup").T_world_body, T_world_cup, atol=1e-9)
    placed = CollisionWorld(spec, dining)
    placed.set_body_pose("cup", T_world_cup)
    rng = np.random.default_rng(2)
    for q in [q_far] + [random_q(spec, rng) for _ in range(50)]:
        assert world.check(q) == placed.check(q)
        assert world.clearance(q) == pytest.approx(placed.clearance(q), abs=1e-6)


def test_held_body_ignores_its_own_gripper_only(spec: RobotSpec, dining: SceneSpec):
    world = CollisionWorld(spec, dining)
    q = spec.keyframe_q("untucked", (-1.0, 0.0, 0.0))
    arm = spec.arms["left"]
    grip = {arm.palm_link, *arm.finger_links}
    world.attach("left", "cup", make_T((-0.05, 0.0, -0.05)))  # pushed back into the wrist
    held = world.check(q).attached_pairs
    assert held and all(body == "cup" and link not in grip for body, link in held)
    world.detach("left", q)
    world.attach("left", "cup", make_T((0.0, 0.0, -0.05)))  # overlapping the palm only
    assert not world.in_collision(q)
    world.detach("left")  # default: the configuration of the last query
    assert {link for link, _ in world.check(q).scene_pairs} & grip
    with pytest.raises(UnknownNameError, match="left"):
        world.attach("middle", "cup", np.eye(4))
    with pytest.raises(ValueError, match="holds nothing"):
        world.detach("right")


# --- ACM, floor, footprint, editing ---------------------------------------------------------------

def test_allow_and_disallow(spec: RobotSpec, dining: SceneSpec):
    world = CollisionWorld(spec, dining)
    q, (a, b) = arm_into_torso(spec, world, "left")
    world.allow(a, b)
    assert not world.check(q).involves(a, b)
    world.disallow(a, b)
    assert world.check(q).involves(a, b)
    q_table = spec.keyframe_q("canonical", (1.05, 0.0, 0.0))  # standing inside the dining table
    pairs = world.check(q_table).scene_pairs
    assert any(body == "table" for _, body in pairs)
    for link, body in pairs:
        world.allow(link, body)
    assert not world.in_collision(q_table)
    world.disallow(*pairs[0])
    assert world.check(q_table).scene_pairs == pairs[:1]
    adjacent = (spec.joints[spec.joint_groups["torso"][0]].parent, spec.joints[spec.joint_groups["torso"][0]].child)
    assert world.is_allowed(*adjacent)
    with pytest.raises(UnknownNameError, match="table"):
        world.allow("tabel", "cup")


def test_floor_never_collides(spec: RobotSpec):
    world = CollisionWorld(spec, floor_and())
    rng = np.random.default_rng(3)
    qs = [rng.uniform(*spec.limits()) for _ in range(300)]
    assert sum(z < -0.01 for z in lowest_z(spec, qs)) >= 10  # some reach through the floor
    for q in qs:
        assert world.check(q).scene_pairs == ()
        assert world.clearance(q) == math.inf
        assert not world.base_footprint_in_collision(*q[spec.group_indices("base")])


def test_base_footprint(spec: RobotSpec, room: SceneSpec, dining: SceneSpec):
    assert not CollisionWorld(spec, room).base_footprint_in_collision(*room.robot_base_xyyaw)
    world = CollisionWorld(spec, dining)
    assert not world.base_footprint_in_collision(0.0, 0.0, 0.0)
    assert world.base_footprint_in_collision(2.9, 0.0, 1.0)  # into the wall
    assert world.base_footprint_in_collision(0.4, 0.6, 0.0)  # into a table leg
    assert not world.base_footprint_in_collision(1.05, 0.0, 0.0)  # between the legs: only the base counts
    assert world.in_collision(spec.keyframe_q("canonical", (1.05, 0.0, 0.0)))


def test_scene_editing(spec: RobotSpec, dining: SceneSpec):
    world = CollisionWorld(spec, dining)
    q = spec.keyframe_q("canonical", (-1.0, 1.0, 0.0))
    assert not world.in_collision(q)
    world.add_body(build_body("crate", "box", T_from_xyyaw(-0.8, 1.0, 0.0)))
    assert "crate" in world.body_names and world.check(q).scene_pairs[0][1] == "crate"
    world.set_body_pose("crate", T_from_xyyaw(-0.2, 1.0, 0.0))
    assert not world.in_collision(q)
    world.remove_body("crate")
    assert "crate" not in world.body_names
    with pytest.raises(ValueError, match="table"):
        world.add_body(dining.body("table"))
    with pytest.raises(UnknownNameError, match="crate"):
        world.set_body_pose("crate", np.eye(4))
    world.set_scene(floor_and())
    assert world.body_names == ("floor",) and not world.in_collision(spec.keyframe_q("canonical", (1.05, 0, 0)))
