"""Baxter's collision geometry and the world pose of every link, shared by checker and emulator.

Geometry comes from the URDF's <collision> elements: spheres, cylinders and boxes as given, and
meshes as the convex hull of their vertices (what pybullet uses for a moving multibody, so the
python-fcl checker and the emulator see the same shapes). Every joint but the right arm's is
frozen at the model's hold pose (`BaxterModel.frozen_joints`), so a link is either static or
rigidly attached to one of the seven arm joints.

Allowed collisions (never reported as self-contact), as the MoveIt setup assistant would have
them: links that are rigidly joined or joined by one joint ("adjacent"), and pairs already in
contact at the start pose, or within `DEFAULT_CLEARANCE` of it ("default": the URDF's coarse
cylinders overlap or nearly touch at the shoulder and elbow). The ball never collides with the
gripper it sits in.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache

import fcl
import numpy as np
from scipy.spatial import ConvexHull, HalfspaceIntersection

from gpn_hil.robot.baxter import (
    BASE_LINK,
    BaxterModel,
    UrdfJoint,
    read_collada_vertices,
    robot_data_share_dir,
    rpy_to_matrix,
    urdf_attribute,
    urdf_child,
)
from gpn_hil.robot.kinematics import axis_rotations

GRIPPER_ROOT_LINK = "right_hand_link"
# Bullet pads convex hulls with a collision margin: near contact, pybullet's Baxter torso measures
# 0.52-0.97 mm (median 0.58 mm) closer to the arm's cylinders than its exact hull does (1,049
# random near-contact configurations). The checker pads its hulls by that median so both agree on
# grazing contacts.
HULL_MARGIN = 0.0006
# Pairs closer than this at the start pose count as "default" contacts: the URDF's cylinders at
# s0/e0 sit 1.7 mm apart there (pybullet measures 0.7 mm) and touch as soon as the arm moves.
DEFAULT_CLEARANCE = 0.005
# Resolution of `fold_limits`: a coarse sweep finds the first contact, bisection the bound.
FOLD_SWEEP_STEP = 0.02
FOLD_TOLERANCE = 1e-4
_PACKAGE_URL = "package://example-robot-data/"


@dataclass(frozen=True)
class CollisionShape:
    """One collision element of a link.

    Attributes:
        link: the link it belongs to.
        kind: 'sphere', 'cylinder', 'box' or 'convex'.
        size: sphere (radius,), cylinder (radius, length), box (x, y, z) full sizes; () for convex.
        origin: (4, 4) pose of the shape in the link frame.
        vertices: (V, 3) hull vertices in the shape frame, convex only.
        faces: (F, 3) hull triangles (indices into vertices), convex only.
        center: (3,) centre of a bounding sphere in the link frame.
        radius: radius of that bounding sphere, m.
    """

    link: str
    kind: str
    size: tuple[float, ...]
    origin: np.ndarray
    vertices: np.ndarray | None
    faces: np.ndarray | None
    center: np.ndarray
    radius: float

    def fcl_geometry(self) -> fcl.CollisionGeometry:
        """A fresh python-fcl geometry of this shape (in its own frame)."""
        if self.kind == "sphere":
            return fcl.Sphere(self.size[0])
        if self.kind == "cylinder":
            return fcl.Cylinder(self.size[0], self.size[1])
        if self.kind == "box":
            return fcl.Box(*self.size)
        # `_shape` sets vertices and faces for every convex shape.
        assert self.vertices is not None and self.faces is not None
        faces = np.hstack([np.full((len(self.faces), 1), 3), self.faces]).ravel()
        return fcl.Convex(self.vertices, len(self.faces), faces)


def _origin(element: ET.Element | None) -> np.ndarray:
    transform = np.eye(4)
    if element is not None:
        transform[:3, :3] = rpy_to_matrix(np.array(element.get("rpy", "0 0 0").split(), float))
        transform[:3, 3] = np.array(element.get("xyz", "0 0 0").split(), float)
    return transform


def _shape(link: str, collision: ET.Element) -> CollisionShape:
    origin = _origin(collision.find("origin"))
    geometry = urdf_child(collision, "geometry")[0]
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    size: tuple[float, ...]
    if geometry.tag == "sphere":
        size = (float(urdf_attribute(geometry, "radius")),)
        radius, local_center = size[0], np.zeros(3)
    elif geometry.tag == "cylinder":
        size = (
            float(urdf_attribute(geometry, "radius")),
            float(urdf_attribute(geometry, "length")),
        )
        radius, local_center = float(np.hypot(size[0], size[1] / 2)), np.zeros(3)
    elif geometry.tag == "box":
        size = tuple(float(v) for v in urdf_attribute(geometry, "size").split())
        radius, local_center = float(np.linalg.norm(size) / 2), np.zeros(3)
    elif geometry.tag == "mesh":
        filename = urdf_attribute(geometry, "filename").replace(_PACKAGE_URL, "")
        points = read_collada_vertices(robot_data_share_dir() / filename)
        scale = geometry.get("scale")
        if scale:
            points = points * np.array(scale.split(), float)
        vertices, faces = _padded_hull(points, HULL_MARGIN)
        size = ()
        local_center = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
        radius = float(np.linalg.norm(vertices - local_center, axis=1).max())
    else:
        raise ValueError(f"link {link}: unsupported collision geometry <{geometry.tag}>")
    center = origin[:3, :3] @ local_center + origin[:3, 3]
    return CollisionShape(
        link=link,
        kind=geometry.tag if geometry.tag != "mesh" else "convex",
        size=size,
        origin=origin,
        vertices=vertices,
        faces=faces,
        center=center,
        radius=radius,
    )


def _padded_hull(points: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull of `points` with every face pushed out by `margin`: (V, 3) vertices, (F, 3)."""
    hull = ConvexHull(points)
    halfspaces = hull.equations.copy()  # rows [n, d] with n·x + d <= 0 inside
    halfspaces[:, 3] -= margin
    inside = points[hull.vertices].mean(axis=0)
    padded = ConvexHull(HalfspaceIntersection(halfspaces, inside).intersections)
    vertices = padded.points[padded.vertices]
    remap = {old: new for new, old in enumerate(padded.vertices)}
    return vertices, np.vectorize(remap.get)(padded.simplices)


def supporting_planes(points: np.ndarray, merge_degrees: float) -> tuple[np.ndarray, np.ndarray]:
    """Few planes whose intersection contains the convex hull of `points`.

    The hull's faces are taken from the largest down; a face whose normal lies within
    `merge_degrees` of one already kept adds nothing. Each kept normal n gets the hull's support
    max_v n·v as its offset, so every plane touches the hull and the polytope they bound contains
    it: the largest of a point's distances beyond the planes is a lower bound of its distance
    from the hull (exact where the nearest feature is a kept face).

    Args:
        points: (V, 3) points, m. merge_degrees: the angle, ≥ 0 (0 keeps every distinct face).

    Returns:
        normals (K, 3), unit, and offsets (K,), m: x is inside where normals @ x ≤ offsets.
    """
    hull = ConvexHull(points)
    normals = hull.equations[:, :3]
    if merge_degrees == 0:
        # Every distinct face: coplanar triangles share a normal (to rounding).
        planes = np.unique(np.round(normals, 9), axis=0)
        planes /= np.linalg.norm(planes, axis=1, keepdims=True)
        return planes, (points @ planes.T).max(axis=0)
    corner = points[hull.simplices]  # (F, 3, 3)
    area = np.linalg.norm(
        np.cross(corner[:, 1] - corner[:, 0], corner[:, 2] - corner[:, 0]), axis=1
    )
    within = np.cos(np.radians(merge_degrees))
    kept: list[np.ndarray] = []
    for face in np.argsort(-area):
        if not kept or max(normal @ normals[face] for normal in kept) < within:
            kept.append(normals[face])
    planes = np.array(kept)
    return planes, (points @ planes.T).max(axis=0)


class LinkKinematics:
    """World poses of every link of the frozen robot, batched over right-arm configurations.

    Each link is static (driver −1) or rigidly attached to the frame of arm joint k (after its
    rotation) by a fixed transform.

    Args:
        model: the Baxter model (URDF joints, frozen joints, base placement).
    """

    def __init__(self, model: BaxterModel) -> None:
        self.model = model
        frozen = dict(model.frozen_joints())
        arm_index = {name: k for k, name in enumerate(model.joint_names)}
        children: dict[str, list[UrdfJoint]] = {}
        for joint in model.joints.values():
            children.setdefault(joint.parent, []).append(joint)
        self.driver: dict[str, int] = {BASE_LINK: -1}
        self.offset: dict[str, np.ndarray] = {BASE_LINK: model.base_transform()}
        joint_pre: dict[int, tuple[int, np.ndarray]] = {}  # parent driver, pre-rotation
        axes: dict[int, np.ndarray] = {}
        stack = [BASE_LINK]
        while stack:
            parent = stack.pop()
            for joint in children.get(parent, []):
                pre = self.offset[parent] @ joint.origin
                if joint.name in arm_index:
                    k = arm_index[joint.name]
                    joint_pre[k] = (self.driver[parent], pre)
                    axes[k] = joint.axis
                    self.driver[joint.child], self.offset[joint.child] = k, np.eye(4)
                else:
                    motion = np.eye(4)
                    if joint.name in frozen and joint.kind == "prismatic":
                        motion[:3, 3] = joint.axis * frozen[joint.name]
                    elif joint.name in frozen:
                        angle = np.array([frozen[joint.name]])
                        motion[:3, :3] = axis_rotations(joint.axis, angle)[0]
                    self.driver[joint.child] = self.driver[parent]
                    self.offset[joint.child] = pre @ motion
                stack.append(joint.child)
        unreached = [model.joint_names[k] for k in range(7) if k not in joint_pre]
        if unreached:
            raise ValueError(f"right-arm joints not reachable from {BASE_LINK}: {unreached}")
        self._joint_pre: list[tuple[int, np.ndarray]] = [joint_pre[k] for k in range(7)]
        self._axes: list[np.ndarray] = [axes[k] for k in range(7)]
        self._z_axis = [bool(np.allclose(axis, [0.0, 0.0, 1.0])) for axis in self._axes]
        for k in range(7):
            if self._joint_pre[k][0] != k - 1:
                raise ValueError("the right-arm joints do not form a serial chain")

    @property
    def joint_axes(self) -> np.ndarray:
        """(7, 3) each right-arm joint's unit rotation axis in its own frame (a copy)."""
        return np.array(self._axes)

    def joint_frames(self, q: np.ndarray) -> np.ndarray:
        """(M, 7, 4, 4) world frames of the arm joints after their rotation, for q (M, 7)."""
        q = np.atleast_2d(q)
        frames = np.zeros((q.shape[0], 7, 4, 4))
        frames[..., 3, 3] = 1.0
        for k in range(7):
            parent, pre = self._joint_pre[k]
            if parent == -1:
                R, p = pre[:3, :3], pre[:3, 3]
            else:
                parent_R, parent_p = frames[:, parent, :3, :3], frames[:, parent, :3, 3]
                # (M, 3, 3) @ (3, 3) as one (3M, 3) @ (3, 3) BLAS call
                R = (parent_R.reshape(-1, 3) @ pre[:3, :3]).reshape(-1, 3, 3)
                p = parent_p + parent_R @ pre[:3, 3]
            if self._z_axis[k]:  # R · Rz(q) mixes only the first two columns: no matmul
                R = np.broadcast_to(R, (q.shape[0], 3, 3))
                cos, sin = np.cos(q[:, k])[:, None], np.sin(q[:, k])[:, None]
                frames[:, k, :3, 0] = R[..., 0] * cos + R[..., 1] * sin
                frames[:, k, :3, 1] = R[..., 1] * cos - R[..., 0] * sin
                frames[:, k, :3, 2] = R[..., 2]
            else:
                frames[:, k, :3, :3] = R @ axis_rotations(self._axes[k], q[:, k])
            frames[:, k, :3, 3] = p
        return frames

    def link_pose(self, link: str, joint_frames: np.ndarray | None = None) -> np.ndarray:
        """World pose of `link`: (4, 4) if static, else (M, 4, 4) from `joint_frames`."""
        k = self.driver[link]
        if k == -1:
            return self.offset[link]
        if joint_frames is None:
            raise ValueError(f"link {link} moves with the arm: its pose needs joint_frames")
        return joint_frames[:, k] @ self.offset[link]

    def descendants(self, link: str) -> set[str]:
        """`link` and every link below it in the tree."""
        parents = {j.child: j.parent for j in self.model.joints.values()}
        found = set()
        for candidate in self.driver:
            walk = candidate
            while walk in parents and walk != link:
                walk = parents[walk]
            if walk == link:
                found.add(candidate)
        return found


@dataclass(frozen=True)
class RobotGeometry:
    """Everything the checker and emulator share about the robot's collision model.

    Attributes:
        shapes: every collision shape, in URDF order.
        kinematics: link poses.
        allowed: frozenset of sorted (link, link) name pairs never reported as self-contact.
        gripper_links: links the held ball never collides with.
    """

    shapes: tuple[CollisionShape, ...]
    kinematics: LinkKinematics
    allowed: frozenset[tuple[str, str]]
    gripper_links: frozenset[str]

    def is_allowed(self, a: str, b: str) -> bool:
        """Whether contact between links a and b is allowed (not a self-collision)."""
        return a == b or (min(a, b), max(a, b)) in self.allowed

    def static_hulls(self) -> tuple[tuple[str, np.ndarray], ...]:
        """(link, (V, 3) world vertices, m) of every convex shape on a link no joint moves
        (the torso, the pedestal), in URDF order."""
        hulls = []
        for shape in self.shapes:
            if shape.kind != "convex" or self.kinematics.driver[shape.link] >= 0:
                continue
            assert shape.vertices is not None  # every convex shape has its hull's vertices
            pose = self.kinematics.link_pose(shape.link) @ shape.origin
            hulls.append((shape.link, shape.vertices @ pose[:3, :3].T + pose[:3, 3]))
        return tuple(hulls)


def _shape_transform(pose: np.ndarray, shape: CollisionShape) -> fcl.Transform:
    world = pose @ shape.origin
    return fcl.Transform(world[:3, :3], world[:3, 3])


@lru_cache(maxsize=2)
def robot_geometry(model: BaxterModel) -> RobotGeometry:
    """The `RobotGeometry` of `model` (built once per model: meshes are parsed and hulled)."""
    root = ET.fromstring(model.urdf_path.read_text())
    shapes = tuple(
        _shape(urdf_attribute(link, "name"), collision)
        for link in root.findall("link")
        for collision in link.findall("collision")
    )
    kinematics = LinkKinematics(model)
    driver = kinematics.driver
    allowed: set[tuple[str, str]] = set()
    links = sorted({s.link for s in shapes})
    for i, a in enumerate(links):
        for b in links[i + 1 :]:
            da, db = driver[a], driver[b]
            if da == db or abs(da - db) == 1:
                allowed.add((a, b))
    frames = kinematics.joint_frames(model.start_pose[None])
    objects = []
    for shape in shapes:
        pose = kinematics.link_pose(shape.link, frames)
        pose = pose if pose.ndim == 2 else pose[0]
        objects.append(fcl.CollisionObject(shape.fcl_geometry(), _shape_transform(pose, shape)))
    request = fcl.DistanceRequest()
    for i, shape_a in enumerate(shapes):
        for j in range(i + 1, len(shapes)):
            shape_b = shapes[j]
            pair = (min(shape_a.link, shape_b.link), max(shape_a.link, shape_b.link))
            if shape_a.link == shape_b.link or pair in allowed:
                continue
            gap = fcl.distance(objects[i], objects[j], request, fcl.DistanceResult())
            if gap <= DEFAULT_CLEARANCE:
                allowed.add(pair)
    gripper = frozenset(kinematics.descendants(GRIPPER_ROOT_LINK))
    return RobotGeometry(shapes, kinematics, frozenset(allowed), gripper)


@lru_cache(maxsize=2)
def fold_limits(model: BaxterModel) -> tuple[np.ndarray, np.ndarray]:
    """(7,) lower and (7,) upper bounds, rad, of each arm joint, inside its limits, between
    which the arm's own shapes on the two sides of that joint stay clear of each other.

    A joint that folds far enough brings the links before it against the links after it: the
    arm collides with itself whatever the other joints do, and no plan through there is
    collision-free, however the rest of it is chosen. Each joint is swept alone from the start
    pose to each limit (the other joints at the start pose) against every pair of arm shapes
    across it that may collide (`RobotGeometry.is_allowed`), with python-fcl; the bound is the
    last clear angle before the first contact, to `FOLD_TOLERANCE`, or the limit where the
    sweep meets none. On Baxter only e1 folds: the upper elbow's cover cylinder meets the upper
    forearm's at e1 ≥ 1.97 rad (and just below 0), whatever e0 and w0, which turn each cylinder
    about its own axis (tests/robot/test_geometry.py checks that).
    """
    geometry = robot_geometry(model)
    kinematics = geometry.kinematics
    arm = [shape for shape in geometry.shapes if kinematics.driver[shape.link] >= 0]
    objects = [fcl.CollisionObject(shape.fcl_geometry(), fcl.Transform()) for shape in arm]
    start = np.asarray(model.start_pose, float)
    lower, upper = model.limits.lower.copy(), model.limits.upper.copy()

    # Per joint, the pairs of arm shapes one on each side of it that may collide.
    driver = [kinematics.driver[shape.link] for shape in arm]
    across = [
        [
            (a, b)
            for a in range(len(arm))
            for b in range(len(arm))
            if driver[a] < joint <= driver[b] and not geometry.is_allowed(arm[a].link, arm[b].link)
        ]
        for joint in range(7)
    ]

    def touching(joint: int, angle: float) -> bool:
        q = start.copy()
        q[joint] = angle
        frames = kinematics.joint_frames(q[None])
        for shape, item in zip(arm, objects, strict=True):
            item.setTransform(_shape_transform(kinematics.link_pose(shape.link, frames)[0], shape))
        request = fcl.CollisionRequest()
        return any(
            fcl.collide(objects[a], objects[b], request, fcl.CollisionResult())
            for a, b in across[joint]
        )

    for joint in range(7):
        for bounds, limit in ((lower, lower[joint]), (upper, upper[joint])):
            steps = max(1, int(np.ceil(abs(limit - start[joint]) / FOLD_SWEEP_STEP)))
            clear = start[joint]
            for angle in np.linspace(start[joint], limit, steps + 1)[1:]:
                if touching(joint, angle):
                    contact = angle
                    while abs(contact - clear) > FOLD_TOLERANCE:
                        middle = 0.5 * (clear + contact)
                        clear, contact = (
                            (clear, middle) if touching(joint, middle) else (middle, contact)
                        )
                    bounds[joint] = clear
                    break
                clear = angle
    for bounds in (lower, upper):  # shared by every caller of the cache
        bounds.setflags(write=False)
    return lower, upper
