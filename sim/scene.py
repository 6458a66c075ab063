"""Constants and small helpers of the simulated world (no pybullet state here).

Shared by :mod:`sim.world` and its parts (:mod:`sim.people`, :mod:`sim.sensors`,
:mod:`sim.arm_errors`): body colours and collision groups, the person and contact
bookkeeping records, pose conversions for pybullet, and the camera intrinsics.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from robocog.geometry import (
    Mat4,
    make_transform,
)
from robocog.scenario import PersonSpec

Array = NDArray[np.float64]

GRAVITY = 9.81  # m/s^2
FLOOR = "floor"
TAG_QUAD = (
    Path(__file__).resolve().parent.parent / "scenarios" / "robots" / "meshes" / "tag_plate.obj"
)

# Collision filter groups: a robot link collides with the world only, and a laser ray,
# cast with mask WORLD_GROUP, can never hit the robot itself.
WORLD_GROUP = 0b01
ROBOT_GROUP = 0b10

# Contact hysteresis on the signed distance of bullet's contact points (metres): a body
# starts touching at CONTACT_ON and stops only beyond CONTACT_OFF, so a base resting
# against a wall is one contact, not a chatter of them.
CONTACT_ON = 0.0
CONTACT_OFF = 0.005

TAG_STANDOFF = 0.001  # m, wall tags are drawn this far in front of their position (no z-fight)
PERSON_MARGIN = 0.05  # m, the gap a polite person keeps to the robot's footprint
CLEARANCE_RANGE = 1.0  # m, min_clearance looks this far and reports it if nothing is closer

CAMERA_NEAR = 0.03  # m, camera clipping planes
CAMERA_FAR = 25.0

# Link names the simulator relies on (scenarios/robots/ursus.urdf)
BASE_LINK = "base_link"
LASER_LINK = "laser_link"
CAMERA_OPTICAL_FRAME = "camera_optical_frame"
GRASP_FRAME = "grasp_frame"
HAND_TAG_LINK = "hand_tag_link"
HAND_TAG_PLATE = 0.08  # m, side of the hand's tag plate in the URDF
JOINT_POSITION_GAIN = 1.0  # bullet's position-motor gain: a joint settles in a few steps
HIDDEN = (0.0, 0.0, -50.0)  # where the target marker waits, out of every view

Colour = tuple[float, float, float, float]
WALL_COLOUR: Colour = (0.80, 0.78, 0.72, 1.0)
BOX_COLOUR: Colour = (0.55, 0.38, 0.22, 1.0)
PERSON_COLOUR: Colour = (0.85, 0.45, 0.35, 1.0)
FLOOR_COLOUR: Colour = (0.45, 0.45, 0.47, 1.0)


@dataclass
class _Person:
    """A walking cylinder's state: arc length ``s`` along its polyline, walking direction."""

    body: int
    spec: PersonSpec
    path: list[tuple[float, float]]  # K vertices, metres, world
    cumulative: list[float]  # K arc lengths at the vertices, metres
    s: float = 0.0
    direction: float = 1.0
    pause_left: float = 0.0
    waiting: bool = False

    @property
    def length(self) -> float:
        return self.cumulative[-1]

    def point_at(self, s: float) -> tuple[float, float]:
        """World (x, y) at arc length ``s`` (metres) along the path (plain floats: hot path)."""
        cumulative = self.cumulative
        index = min(max(bisect.bisect_right(cumulative, s) - 1, 0), len(cumulative) - 2)
        start, end = cumulative[index], cumulative[index + 1]
        t = (s - start) / (end - start) if end > start else 0.0
        (x1, y1), (x2, y2) = self.path[index], self.path[index + 1]
        return x1 + t * (x2 - x1), y1 + t * (y2 - y1)


@dataclass
class _ContactTracker:
    """Rising edges of robot contacts, with hysteresis (see CONTACT_ON / CONTACT_OFF)."""

    touching: set[int] = field(default_factory=set)
    pending: list[str] = field(default_factory=list)
    count: int = 0


def _quaternion_yaw(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


def _matrix_to_quaternion(rotation: Array) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a 3x3 rotation matrix (Shepperd's method, numerically safe)."""
    m = rotation
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        return ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    i = int(np.argmax(np.diag(m)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (m[j, i] + m[i, j]) / s
    q[k] = (m[k, i] + m[i, k]) / s
    q[3] = (m[k, j] - m[j, k]) / s
    return (q[0], q[1], q[2], q[3])


def _pose_matrix(position: tuple[float, ...], orientation: tuple[float, ...]) -> Mat4:
    """4x4 from a pybullet (position, quaternion xyzw) pair."""
    rotation = np.asarray(pb.getMatrixFromQuaternion(orientation)).reshape(3, 3)
    return make_transform(rotation, np.asarray(position))


def wall_tag_pose(position: tuple[float, float, float], yaw: float) -> Mat4:
    """world_T_tag of the wall tag a TagSpec describes: centre ``position``, facing ``yaw``.

    The tag's z is the horizontal facing direction, its y is world up (the tag stands
    upright) and its x = y cross z is to the right of a viewer facing the tag. The plate is
    drawn TAG_STANDOFF in front of ``position`` (so a tag placed on a wall's face is not
    lost in it), and this pose is the drawn one.
    """
    z_axis = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    y_axis = np.array([0.0, 0.0, 1.0])
    centre = np.asarray(position, dtype=float) + TAG_STANDOFF * z_axis
    return make_transform(np.column_stack([np.cross(y_axis, z_axis), y_axis, z_axis]), centre)


def camera_intrinsics(width: int, height: int, fov_deg: float) -> Array:
    """The pinhole K (3x3, pixels) of :meth:`SimWorld.render_camera` at this size and fov.

    ``fov_deg`` is the *vertical* field of view (pybullet's convention); pixels are square,
    so ``fx = fy = (height / 2) / tan(fov / 2)``. The principal point is where pybullet's
    tiny renderer puts the optical axis in OpenCV pixel coordinates (integers at the
    points the rasteriser samples): ``cx = width / 2``, ``cy = height / 2 - 1``. The
    renderer samples each pixel at its corner, not its centre, and its flip to top-down rows
    shifts by one more row; both were measured by rendering edges at known sub-pixel
    positions (tests/test_sim_world.py checks it).

    The projection matrix that goes with it is ``pb.computeProjectionMatrixFOV(fov_deg,
    width / height, near, far)``: its [0, 0] element is ``2 fx / width`` and [1, 1] is
    ``2 fy / height``, with the axis through the image centre.
    """
    focal = 0.5 * height / math.tan(math.radians(fov_deg) / 2.0)
    return np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0 - 1.0], [0.0, 0.0, 1.0]])
