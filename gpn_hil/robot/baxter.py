"""The Baxter robot: its URDF (from the `example-robot-data` package), right-arm chain and limits.

The URDF and meshes are never copied into this repository. They are located in the installed
`example-robot-data` distribution at run time; `resolved_urdf_path()` writes a derived copy with
`package://` paths made absolute into a cache directory, because pybullet cannot resolve ROS
package URLs itself.

World frame: Baxter's `base` link sits at (0, 0, h) facing +x, with h chosen so that the lowest
point of the pedestal's collision mesh touches the floor z = 0.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from importlib import metadata
from pathlib import Path

import numpy as np

from gpn_hil.files import write_atomic
from gpn_hil.robot.config import RIGHT_ARM_JOINTS, BaxterConfig

logger = logging.getLogger(__name__)

ROBOT_DATA_DISTRIBUTION = "example-robot-data"
_SHARE_DIR = "cmeel.prefix/share/example-robot-data"
_URDF_IN_SHARE = "robots/baxter_description/urdf/baxter.urdf"
_PACKAGE_URL = "package://example-robot-data/"
LEFT_ARM_JOINTS = tuple(name.replace("right_", "left_") for name in RIGHT_ARM_JOINTS)
BASE_LINK = "base"
TOOL_LINK = "right_gripper"
PEDESTAL_LINK = "pedestal"


class MissingRobotDescriptionError(RuntimeError):
    """The Baxter URDF could not be found in the installed packages."""


def robot_data_share_dir() -> Path:
    """Directory of the installed `example-robot-data` share tree (holds robots/...).

    Raises:
        MissingRobotDescriptionError: the package is not installed, or holds no Baxter URDF.
    """
    try:
        dist = metadata.distribution(ROBOT_DATA_DISTRIBUTION)
    except metadata.PackageNotFoundError as exc:
        raise MissingRobotDescriptionError(
            f"The Baxter URDF comes from the '{ROBOT_DATA_DISTRIBUTION}' package, which is not "
            f"installed. Install it with: pip install {ROBOT_DATA_DISTRIBUTION}"
        ) from exc
    share = Path(str(dist.locate_file(_SHARE_DIR)))
    if not (share / _URDF_IN_SHARE).is_file():
        raise MissingRobotDescriptionError(
            f"'{ROBOT_DATA_DISTRIBUTION}' is installed but {share / _URDF_IN_SHARE} is missing. "
            f"Reinstall it with: pip install --force-reinstall {ROBOT_DATA_DISTRIBUTION}"
        )
    return share


def source_urdf_path() -> Path:
    """Path of the Baxter URDF inside the installed `example-robot-data` package."""
    return robot_data_share_dir() / _URDF_IN_SHARE


def _cache_dir() -> Path:
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    path = Path(root) / "gpn-hil"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        path = Path(tempfile.gettempdir()) / "gpn-hil"
        path.mkdir(parents=True, exist_ok=True)
    return path


def _add_missing_inertials(urdf_text: str) -> str:
    # pybullet gives a link without <inertial> a mass of 1 kg; Baxter's URDF has several such
    # frame-only links at the wrist (e.g. right_gripper), which would hang kilograms off the
    # hand. ROS treats them as massless, so give them a negligible mass instead.
    root = ET.fromstring(urdf_text)
    for link in root.findall("link"):
        if link.find("inertial") is None:
            inertial = ET.SubElement(link, "inertial")
            ET.SubElement(inertial, "mass", value="1e-6")
            ET.SubElement(
                inertial, "inertia", ixx="1e-9", ixy="0", ixz="0", iyy="1e-9", iyz="0", izz="1e-9"
            )
    return ET.tostring(root, encoding="unicode")


def _freeze_joints(urdf_text: str, frozen: dict[str, float]) -> str:
    # A joint that never moves during a throw still costs pybullet a degree of freedom and a
    # motor every physics step; turning it into a fixed joint at its hold position (baked into
    # the joint origin) keeps its links, names and collision shapes but not that cost.
    root = ET.fromstring(urdf_text)
    seen = set()
    for element in root.findall("joint"):
        name = element.get("name")
        if name not in frozen:
            continue
        seen.add(name)
        joint = _parse_joint(element)
        motion = np.eye(4)
        if joint.kind == "prismatic":
            motion[:3, 3] = joint.axis * frozen[name]
        else:
            motion[:3, :3] = _axis_angle_matrix(joint.axis, frozen[name])
        transform = joint.origin @ motion
        origin = element.find("origin")
        if origin is None:
            origin = ET.SubElement(element, "origin")
        origin.set("xyz", " ".join(f"{v:.12g}" for v in transform[:3, 3]))
        origin.set("rpy", " ".join(f"{v:.12g}" for v in matrix_to_rpy(transform[:3, :3])))
        element.set("type", "fixed")
    missing = set(frozen) - seen
    if missing:
        raise ValueError(f"cannot freeze joints missing from the URDF: {sorted(missing)}")
    return ET.tostring(root, encoding="unicode")


@lru_cache(maxsize=4)
def resolved_urdf_path(frozen_joints: tuple[tuple[str, float], ...] = ()) -> Path:
    """A copy of the Baxter URDF that pybullet can load: absolute mesh paths, no 1 kg dummy links.

    Args:
        frozen_joints: (joint name, position) pairs to turn into fixed joints at that position.

    Written atomically into the user cache directory, named by its content hash, so concurrent
    processes never see a half-written file.
    """
    share = robot_data_share_dir()
    text = (share / _URDF_IN_SHARE).read_text()
    text = text.replace(_PACKAGE_URL, str(share) + "/")
    text = _add_missing_inertials(text)
    if frozen_joints:
        text = _freeze_joints(text, dict(frozen_joints))
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    path = _cache_dir() / f"baxter_resolved_{digest}.urdf"
    if not path.exists():
        write_atomic(path, lambda handle: handle.write(text.encode()))
    return path


def read_collada_vertices(path: Path) -> np.ndarray:
    """Vertex positions of every mesh in a COLLADA (.DAE) file, in metres.

    Baxter's collision meshes hold one geometry each under an identity node transform in metre
    units; this reader checks both assumptions rather than silently mis-scaling.

    Returns:
        (V, 3) float array of vertex positions.
    """
    text = Path(path).read_text()
    unit = re.search(r'<unit[^>]*meter="([0-9.eE+-]+)"', text)
    scale = float(unit.group(1)) if unit else 1.0
    for matrix in re.findall(r"<matrix[^>]*>([^<]*)</matrix>", text):
        if not np.allclose(np.array(matrix.split(), float), np.eye(4).ravel()):
            raise ValueError(f"{path}: non-identity node transform is not supported")
    arrays = re.findall(r'<float_array id="([^"]*positions[^"]*)"[^>]*>([^<]*)</float_array>', text)
    if not arrays:
        raise ValueError(f"{path}: no vertex position array found")
    vertices = np.concatenate([np.array(a.split(), float).reshape(-1, 3) for _, a in arrays])
    return vertices * scale


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes X, then Y, then Z) to a 3×3 rotation matrix."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_rpy(R: np.ndarray) -> np.ndarray:
    """Inverse of `rpy_to_matrix` (pitch kept in [-π/2, π/2])."""
    pitch = np.arcsin(np.clip(-R[2, 0], -1.0, 1.0))
    if abs(np.cos(pitch)) > 1e-9:
        roll = np.arctan2(R[2, 1], R[2, 2])
        yaw = np.arctan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: only roll − yaw (or roll + yaw) is defined; put it all in roll
        roll, yaw = np.arctan2(-R[1, 2], R[1, 1]), 0.0
    return np.array([roll, pitch, yaw])


def _axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


@dataclass(frozen=True)
class UrdfJoint:
    """One joint of the URDF as the kinematics needs it.

    Attributes:
        name: joint name.
        kind: 'fixed', 'revolute', 'continuous' or 'prismatic'.
        parent, child: link names.
        origin: (4, 4) transform of the child frame in the parent frame at q = 0.
        axis: (3,) unit axis in the child frame.
    """

    name: str
    kind: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray


@dataclass(frozen=True)
class JointLimits:
    """Limits of the 7 right-arm joints, each a (7,) array in the order of `RIGHT_ARM_JOINTS`.

    Position, velocity and effort come from the URDF; acceleration and jerk from `BaxterConfig`.
    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    effort: np.ndarray


def urdf_attribute(element: ET.Element, name: str) -> str:
    """The value of a required URDF attribute.

    Raises:
        ValueError: `element` has no attribute `name` (a malformed URDF).
    """
    value = element.get(name)
    if value is None:
        label = element.get("name")
        where = f"<{element.tag} name={label!r}>" if label is not None else f"<{element.tag}>"
        raise ValueError(f"malformed URDF: {where} has no '{name}' attribute")
    return value


def urdf_child(element: ET.Element, tag: str) -> ET.Element:
    """The first `<tag>` child of a URDF element, which must be present.

    Raises:
        ValueError: `element` has no `<tag>` child (a malformed URDF).
    """
    child = element.find(tag)
    if child is None:
        label = element.get("name")
        where = f"<{element.tag} name={label!r}>" if label is not None else f"<{element.tag}>"
        raise ValueError(f"malformed URDF: {where} has no <{tag}> element")
    return child


def _parse_joint(element: ET.Element) -> UrdfJoint:
    origin = element.find("origin")
    xyz = np.array((origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split(), float)
    rpy = np.array((origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split(), float)
    transform = np.eye(4)
    transform[:3, :3] = rpy_to_matrix(rpy)
    transform[:3, 3] = xyz
    axis_el = element.find("axis")
    axis = np.array(
        (urdf_attribute(axis_el, "xyz") if axis_el is not None else "1 0 0").split(), float
    )
    return UrdfJoint(
        name=urdf_attribute(element, "name"),
        kind=urdf_attribute(element, "type"),
        parent=urdf_attribute(urdf_child(element, "parent"), "link"),
        child=urdf_attribute(urdf_child(element, "child"), "link"),
        origin=transform,
        axis=axis / np.linalg.norm(axis),
    )


def _parse_joints(urdf_text: str) -> dict[str, UrdfJoint]:
    joints = (_parse_joint(element) for element in ET.fromstring(urdf_text).findall("joint"))
    return {joint.name: joint for joint in joints}


class BaxterModel:
    """Everything the planner, forward model and emulator need to know about the robot.

    Attributes:
        config: the choices not in the URDF (start pose, accel/jerk limits, ball).
        joint_names: the 7 right-arm joint names, s0 to w2.
        limits: `JointLimits` of those joints.
        start_pose: (7,) fixed start configuration, rad.
        base_height: z of the `base` link above the floor, m.
        joints: every URDF joint by name.
        chain: joints from `base` to `right_gripper`, root first.
        ball_radius: m.
    """

    def __init__(self, config: BaxterConfig | None = None) -> None:
        self.config = config or BaxterConfig()
        self.urdf_path = source_urdf_path()
        urdf_text = self.urdf_path.read_text()
        self.joints = _parse_joints(urdf_text)
        self.joint_names = RIGHT_ARM_JOINTS
        self.limits = self._read_limits(urdf_text)
        self.start_pose = np.array(self.config.start_pose, float)
        self._check_start_pose()
        self.base_height = self._pedestal_height()
        self.chain = self._chain_to(TOOL_LINK)
        self.ball_radius = self.config.ball.radius

    def _read_limits(self, urdf_text: str) -> JointLimits:
        by_name = {j.get("name"): j for j in ET.fromstring(urdf_text).findall("joint")}
        rows = []
        for name in RIGHT_ARM_JOINTS:
            limit = urdf_child(by_name[name], "limit")
            rows.append(
                [float(urdf_attribute(limit, k)) for k in ("lower", "upper", "velocity", "effort")]
            )
        lower, upper, velocity, effort = np.array(rows).T
        return JointLimits(
            lower=lower,
            upper=upper,
            velocity=velocity,
            acceleration=np.array(self.config.acceleration_limits, float),
            jerk=np.array(self.config.jerk_limits, float),
            effort=effort,
        )

    def _check_start_pose(self) -> None:
        if self.start_pose.shape != (7,):
            raise ValueError(f"start_pose needs 7 joint angles, got {self.start_pose.shape}")
        outside = (self.start_pose < self.limits.lower) | (self.start_pose > self.limits.upper)
        if outside.any():
            names = [n for n, o in zip(self.joint_names, outside, strict=True) if o]
            raise ValueError(f"start_pose is outside the joint limits at {names}")

    def _pedestal_height(self) -> float:
        pedestal = next(j for j in self.joints.values() if j.child == PEDESTAL_LINK)
        if pedestal.parent != "torso" or self.joints["torso_t0"].parent != BASE_LINK:
            raise ValueError("unexpected Baxter URDF: pedestal is not fixed under base/torso")
        mesh_dir = robot_data_share_dir() / "robots/baxter_description/meshes/base"
        vertices = read_collada_vertices(mesh_dir / "pedestal_link_collision.DAE")
        lowest = (vertices @ pedestal.origin[:3, :3].T + pedestal.origin[:3, 3])[:, 2].min()
        return float(-lowest)

    def _chain_to(self, link: str) -> tuple[UrdfJoint, ...]:
        by_child = {j.child: j for j in self.joints.values()}
        chain = []
        while link != BASE_LINK:
            joint = by_child[link]
            chain.append(joint)
            link = joint.parent
        chain.reverse()
        moving = [j.name for j in chain if j.kind != "fixed"]
        if tuple(moving) != RIGHT_ARM_JOINTS:
            raise ValueError(f"unexpected moving joints from base to {TOOL_LINK}: {moving}")
        return tuple(chain)

    def frozen_joints(self) -> tuple[tuple[str, float], ...]:
        """(name, position) of every movable joint that is not the right arm's, sorted by name.

        Only the right arm moves during a throw: the left arm is held at its configured pose,
        the head and both grippers' fingers at zero (fingers closed).
        """
        left = dict(zip(LEFT_ARM_JOINTS, self.config.left_arm_pose, strict=True))
        movable = [
            j.name
            for j in self.joints.values()
            if j.kind != "fixed" and j.name not in RIGHT_ARM_JOINTS
        ]
        return tuple((name, float(left.get(name, 0.0))) for name in sorted(movable))

    def base_transform(self) -> np.ndarray:
        """(4, 4) pose of the `base` link in the world frame."""
        transform = np.eye(4)
        transform[2, 3] = self.base_height
        return transform


@lru_cache(maxsize=1)
def default_model() -> BaxterModel:
    """The `BaxterModel` with default configuration, built once per process."""
    return BaxterModel()
