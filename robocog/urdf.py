"""A small URDF reader: the robot's kinematic tree as plain data, for the InnerModel.

The simulator reads the URDF with pybullet and the arm's inverse kinematics with
pinocchio; what the blackboard needs is lighter: which frames exist, how they hang
together and which ones move. That is all this module extracts, with ``xml.etree``, so it
runs anywhere. Transforms are 4x4 numpy arrays named ``parent_T_child`` (URDF joint
origins: translation in metres, rotation from roll-pitch-yaw on fixed axes).

:func:`robot_frames` turns the tree into InnerModel-shaped nodes in parent-first order. A
movable joint becomes its own ``"Joint"`` node between the parent link and the child link
(as RoboComp's InnerModel does), so the joint angle rotates exactly one node:
``parent_T_child(q) = origin @ rotation(axis, q)`` (revolute) or ``origin @ translation(axis q)``
(prismatic); the child link then hangs on it with the identity. A fixed joint folds into
its child link's node.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robocog.geometry import Array, Mat4, make_transform, rot_axis, rpy_to_matrix

MOVABLE = ("revolute", "continuous", "prismatic")
JOINT_TYPES = (*MOVABLE, "fixed", "floating", "planar")

# InnerModel node types for special links (the paper's N -> {Robot, Joint, Laser, RGBD, ...})
SENSOR_NODE_TYPES = {"laser_link": "Laser", "camera_link": "RGBD", "imu_link": "IMU"}


class UrdfError(ValueError):
    """A URDF this reader cannot use; the message names the file and the element."""


@dataclass(frozen=True)
class Limits:
    """Joint limits: position (rad or m), effort (N m or N), velocity (rad/s or m/s)."""

    lower: float = -math.inf
    upper: float = math.inf
    effort: float = math.inf
    velocity: float = math.inf


@dataclass(frozen=True)
class UrdfLink:
    name: str
    has_geometry: bool  # any visual or collision element
    mass: float  # kg, 0 when no inertial


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    type: str  # one of JOINT_TYPES
    parent: str
    child: str
    origin: Mat4  # parent_T_joint at zero position
    axis: Array  # (3,) unit vector in the joint frame
    limits: Limits

    @property
    def movable(self) -> bool:
        return self.type in MOVABLE

    def parent_T_child(self, position: float = 0.0) -> Mat4:
        """Transform parent link <- child link at joint ``position`` (rad or m)."""
        if self.type in ("revolute", "continuous"):
            return self.origin @ make_transform(rotation=rot_axis(self.axis, position))
        if self.type == "prismatic":
            return self.origin @ make_transform(translation=self.axis * position)
        return self.origin


@dataclass(frozen=True)
class UrdfModel:
    """The kinematic tree: links and joints by name, the root link, children per link."""

    name: str
    root: str
    links: dict[str, UrdfLink]
    joints: dict[str, UrdfJoint]
    children: dict[str, list[str]] = field(repr=False)  # link -> names of joints below it

    @property
    def movable_joints(self) -> list[UrdfJoint]:
        """Movable joints in parent-first (depth-first) order."""
        return [joint for joint in self.joints_in_order() if joint.movable]

    def joints_in_order(self) -> list[UrdfJoint]:
        """All joints parent-first: depth-first from the root, siblings in file order."""
        ordered: list[UrdfJoint] = []
        stack = list(reversed(self.children[self.root]))
        while stack:
            joint = self.joints[stack.pop()]
            ordered.append(joint)
            stack.extend(reversed(self.children[joint.child]))
        return ordered

    def link_pose(self, link: str, positions: dict[str, float] | None = None) -> Mat4:
        """root_T_link at the given joint positions (missing joints at zero)."""
        positions = positions or {}
        by_child = {joint.child: joint for joint in self.joints.values()}
        transform = np.eye(4)
        while link != self.root:
            joint = by_child[link]
            transform = joint.parent_T_child(positions.get(joint.name, 0.0)) @ transform
            link = joint.parent
        return transform


@dataclass(frozen=True)
class Frame:
    """One InnerModel node from the URDF.

    name: link or movable-joint name. parent: the parent node's name (None for the root).
    parent_T_child: 4x4 at zero joint position. node_type: "Robot" (root), "Joint"
    (movable joint), "Laser", "RGBD", "IMU" (sensor links), "Link" (a link with geometry)
    or "Transform" (a bare frame). joint_type/axis/limits describe the joint for "Joint"
    nodes; for other nodes joint_type is "fixed" and axis is zero.
    """

    name: str
    parent: str | None
    parent_T_child: Mat4
    node_type: str
    joint_type: str = "fixed"
    axis: Array = field(default_factory=lambda: np.zeros(3))
    limits: Limits = Limits()


def _floats(text: str | None, count: int, default: float, where: str) -> Array:
    if text is None:
        return np.full(count, default)
    try:
        values = np.array([float(v) for v in text.split()])
    except ValueError:
        raise UrdfError(f"{where}: expected {count} numbers, got {text!r}") from None
    if values.shape != (count,):
        raise UrdfError(f"{where}: expected {count} numbers, got {text!r}")
    return values


def _origin(element: ET.Element | None, where: str) -> Mat4:
    if element is None:
        return np.eye(4)
    xyz = _floats(element.get("xyz"), 3, 0.0, f"{where} origin xyz")
    rpy = _floats(element.get("rpy"), 3, 0.0, f"{where} origin rpy")
    return make_transform(rpy_to_matrix(*rpy), xyz)


def _limits(element: ET.Element | None) -> Limits:
    if element is None:
        return Limits()

    def value(key: str, default: float) -> float:
        text = element.get(key)
        return float(text) if text is not None else default

    return Limits(
        value("lower", -math.inf),
        value("upper", math.inf),
        value("effort", math.inf),
        value("velocity", math.inf),
    )


def parse_urdf(path: str | Path) -> UrdfModel:
    """Read ``path`` into a :class:`UrdfModel`; raise :class:`UrdfError` naming what is wrong."""
    path = Path(path)
    try:
        robot = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise UrdfError(f"{path}: cannot read URDF: {exc}") from None
    if robot.tag != "robot":
        raise UrdfError(f"{path}: root element is <{robot.tag}>, expected <robot>")

    links: dict[str, UrdfLink] = {}
    for element in robot.findall("link"):
        name = element.get("name", "")
        mass_element = element.find("inertial/mass")
        mass = float(mass_element.get("value", 0.0)) if mass_element is not None else 0.0
        has_geometry = element.find("visual") is not None or element.find("collision") is not None
        links[name] = UrdfLink(name, has_geometry, mass)

    joints: dict[str, UrdfJoint] = {}
    for element in robot.findall("joint"):
        name = element.get("name", "")
        where = f"{path}: joint {name!r}"
        kind = element.get("type", "")
        if kind not in JOINT_TYPES:
            raise UrdfError(f"{where}: unknown type {kind!r}")
        parent_element, child_element = element.find("parent"), element.find("child")
        if parent_element is None or child_element is None:
            raise UrdfError(f"{where}: needs <parent> and <child>")
        parent, child = parent_element.get("link", ""), child_element.get("link", "")
        for link in (parent, child):
            if link not in links:
                raise UrdfError(f"{where}: refers to unknown link {link!r}")
        axis_element = element.find("axis")
        axis = _floats(
            axis_element.get("xyz") if axis_element is not None else None, 3, 0.0, f"{where} axis"
        )
        if axis_element is None:
            axis = np.array([1.0, 0.0, 0.0])  # the URDF default
        if kind in MOVABLE:
            if np.linalg.norm(axis) < 1e-9:
                raise UrdfError(f"{where}: axis is zero")
            axis = axis / np.linalg.norm(axis)
        joints[name] = UrdfJoint(
            name,
            kind,
            parent,
            child,
            _origin(element.find("origin"), where),
            axis,
            _limits(element.find("limit")),
        )

    children: dict[str, list[str]] = {name: [] for name in links}
    has_parent: set[str] = set()
    for joint in joints.values():
        if joint.child in has_parent:
            raise UrdfError(f"{path}: link {joint.child!r} has two parent joints")
        has_parent.add(joint.child)
        children[joint.parent].append(joint.name)
    roots = [name for name in links if name not in has_parent]
    if len(roots) != 1:
        raise UrdfError(f"{path}: expected one root link, found {roots}")
    model = UrdfModel(robot.get("name", path.stem), roots[0], links, joints, children)
    if len(model.joints_in_order()) != len(joints):
        raise UrdfError(f"{path}: the joints do not form a tree (a cycle?)")
    return model


def _node_type(link: UrdfLink, is_root: bool) -> str:
    if is_root:
        return "Robot"
    if link.name in SENSOR_NODE_TYPES:
        return SENSOR_NODE_TYPES[link.name]
    return "Link" if link.has_geometry else "Transform"


def robot_frames(urdf_path: str | Path) -> list[Frame]:
    """The robot's InnerModel nodes, parent before child (see the module docstring)."""
    model = parse_urdf(urdf_path)
    frames = [Frame(model.root, None, np.eye(4), "Robot")]
    for joint in model.joints_in_order():
        child = model.links[joint.child]
        if joint.movable:
            frames.append(
                Frame(
                    joint.name,
                    joint.parent,
                    joint.origin,
                    "Joint",
                    joint.type,
                    joint.axis.copy(),
                    joint.limits,
                )
            )
            frames.append(Frame(child.name, joint.name, np.eye(4), _node_type(child, False)))
        else:
            frames.append(Frame(child.name, joint.parent, joint.origin, _node_type(child, False)))
    return frames
