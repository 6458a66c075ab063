"""Planar and spatial geometry on plain numpy arrays.

Two layers, as in spatialmath: functions on arrays here, no pose classes. A planar pose is
``(x, y, yaw)`` in metres and radians; a spatial pose is a 4x4 homogeneous matrix named by
what it maps, ``world_T_base`` takes points in the base frame into the world frame. Angles
are wrapped to (-pi, pi]. Everything is vectorised over leading axes where it says so.

The planar distance rules live here once, for every user (planner, band, controller,
scenario checks, the web page): the distance from points to segments
(:func:`closest_on_segments`, :func:`point_segment_distance`, and the row-by-row
:func:`paired_point_segment_distance2`), one segment crossing rule (:func:`segments_cross`:
touching counts, collinear pairs are left to the endpoint distances, which are exact there),
and the clearance a disc robot needs from a map segment (:func:`wall_clearance`: map
segments are wall centre lines, so the robot radius grows by half the wall thickness, plus
any margin).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
Mat4 = Array  # (4, 4) homogeneous transform
Pose2 = Array  # (3,) x, y, yaw
Points2 = Array  # (N, 2) metres
Points3 = Array  # (N, 3) metres
Segments = Array  # (M, 4) x1, y1, x2, y2 metres


def wrap_angle(angle: Array | float) -> Array | float:
    """Wrap radians to (-pi, pi]; works elementwise on arrays."""
    wrapped = np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2.0 * np.pi)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def rot_z(yaw: float) -> Array:
    """3x3 rotation about z by ``yaw`` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_axis(axis: Array, angle: float) -> Array:
    """3x3 rotation of ``angle`` radians about the unit ``axis`` (Rodrigues)."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> Array:
    """3x3 rotation from URDF roll-pitch-yaw (fixed axes x, then y, then z)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_rpy(rotation: Array) -> tuple[float, float, float]:
    """Inverse of :func:`rpy_to_matrix`. At pitch = +-pi/2 (gimbal lock: the grasp with the
    hand's back up is exactly there) only roll - yaw (or roll + yaw) is defined: yaw is then
    taken as 0 and the whole turn goes into roll, so the round trip is still exact."""
    sine = -float(np.clip(rotation[2, 0], -1.0, 1.0))
    pitch = float(np.arcsin(sine))
    if abs(sine) > 1.0 - 1e-9:
        # R = [[0, s*sr - ..]]: with yaw 0, R[0, 1] = sp*sr and R[0, 2] = sp*cr
        roll = float(np.arctan2(sine * rotation[0, 1], sine * rotation[0, 2]))
        return roll, float(np.copysign(np.pi / 2, sine)), 0.0
    roll = float(np.arctan2(rotation[2, 1], rotation[2, 2]))
    yaw = float(np.arctan2(rotation[1, 0], rotation[0, 0]))
    return roll, pitch, yaw


def make_transform(rotation: Array | None = None, translation: Array | None = None) -> Mat4:
    """4x4 transform from a 3x3 rotation and a 3-vector translation."""
    transform = np.eye(4)
    if rotation is not None:
        transform[:3, :3] = rotation
    if translation is not None:
        transform[:3, 3] = translation
    return transform


def invert_transform(transform: Mat4) -> Mat4:
    """Inverse of a rigid 4x4 transform, using R^T instead of a general inverse."""
    inverse = np.eye(4)
    rotation_t = transform[:3, :3].T
    inverse[:3, :3] = rotation_t
    inverse[:3, 3] = -rotation_t @ transform[:3, 3]
    return inverse


def apply_transform(transform: Mat4, points: Points3) -> Points3:
    """Map (N, 3) points through a 4x4 transform."""
    points = np.asarray(points, dtype=float)
    return points @ transform[:3, :3].T + transform[:3, 3]


def pose2_to_matrix(pose: Pose2, z: float = 0.0) -> Mat4:
    """4x4 transform of a planar pose (x, y, yaw) lifted to height ``z``."""
    return make_transform(rot_z(pose[2]), np.array([pose[0], pose[1], z]))


def matrix_to_pose2(transform: Mat4) -> Pose2:
    """Planar pose (x, y, yaw) of a 4x4 transform (its projection on the floor)."""
    return np.array(
        [transform[0, 3], transform[1, 3], np.arctan2(transform[1, 0], transform[0, 0])]
    )


def compose2(a: Pose2, b: Pose2) -> Pose2:
    """Planar pose composition a ⊕ b (b expressed in a's frame)."""
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array(
        [a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(a[2] + b[2])]
    )


def relative2(a: Pose2, b: Pose2) -> Pose2:
    """Planar pose of b in a's frame, a ⊖ b, so that compose2(a, relative2(a, b)) == b."""
    c, s = np.cos(a[2]), np.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[2] - a[2])])


def wall_clearance(robot_radius: float, wall_thickness: float, margin: float = 0.0) -> float:
    """Metres a disc robot's centre must keep from a map segment (a wall's centre line):
    its radius + half the wall thickness + ``margin``."""
    return robot_radius + 0.5 * wall_thickness + margin


def _closest_parts(points: Points2, segments: Segments) -> tuple[Array, ...]:
    """The points' x, y (N, 1) and the closest points' x, y (N, M) on M segments."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    segments = np.atleast_2d(np.asarray(segments, dtype=float))
    ax, ay = segments[:, 0], segments[:, 1]
    dx, dy = segments[:, 2] - ax, segments[:, 3] - ay
    length2 = np.maximum(dx * dx + dy * dy, 1e-18)
    x, y = points[:, 0:1], points[:, 1:2]
    t = (x - ax) * dx
    t += (y - ay) * dy
    t /= length2
    np.clip(t, 0.0, 1.0, out=t)
    closest_y = t * dy
    closest_y += ay
    t *= dx
    t += ax  # now the closest points' x
    return x, y, t, closest_y


def closest_on_segments(points: Points2, segments: Segments) -> tuple[Array, Array]:
    """Distances (N, M), metres, and closest points (N, M, 2) from N points to M segments."""
    x, y, closest_x, closest_y = _closest_parts(points, segments)
    closest = np.stack([closest_x, closest_y], axis=-1)
    return _distance(x, y, closest_x, closest_y), closest


def point_segment_distance(points: Points2, segments: Segments) -> Array:
    """Distances (N, M) from each of N points to each of M segments, metres.

    Hot (the people tracker, the band and the controller call it on every scan against
    every map face): separate x and y planes, in place, no (N, M, 2) temporaries -- several
    times faster than the stacked form at 541 points x 200 faces, with the same operations
    in the same order, so the same floats (runs are chaotic: a last-bit change in a
    distance can change where a tour goes).
    """
    return _distance(*_closest_parts(points, segments))


def _distance(x: Array, y: Array, closest_x: Array, closest_y: Array) -> Array:
    """|(x, y) - closest| (N, M); overwrites ``closest_x`` and ``closest_y``."""
    ex = np.subtract(x, closest_x, out=closest_x)
    ey = np.subtract(y, closest_y, out=closest_y)
    ex *= ex
    ey *= ey
    ex += ey
    return np.sqrt(ex, out=ex)


def paired_point_segment_distance2(points: Points2, a: Points2, b: Points2) -> Array:
    """(P,) squared distance from points[i] to segment a[i]-b[i] (row by row), metres^2."""
    ab = b - a
    length2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    t = np.clip(np.einsum("ij,ij->i", points - a, ab) / length2, 0.0, 1.0)
    delta = points - (a + t[:, None] * ab)
    return np.einsum("ij,ij->i", delta, delta)


def segments_cross(p0: Array, p1: Array, q0: Array, q1: Array) -> NDArray[np.bool_]:
    """True where segment p0-p1 crosses or touches q0-q1 (arrays (..., 2), broadcast).

    Collinear pairs count as not crossing: whoever needs a distance takes it from the
    endpoint distances, which are exact for them (and 0 when they overlap)."""

    def orient(a: Array, b: Array, c: Array) -> Array:
        return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (
            c[..., 0] - a[..., 0]
        )

    d1, d2 = orient(q0, q1, p0), orient(q0, q1, p1)
    d3, d4 = orient(p0, p1, q0), orient(p0, p1, q1)
    return (d1 * d2 <= 0.0) & (d3 * d4 <= 0.0) & ~((d1 == 0.0) & (d2 == 0.0))


def segments_intersect(p: Segments, q: Segments) -> NDArray[np.bool_]:
    """(N, M) boolean: does segment p[i] cross or touch segment q[j] (:func:`segments_cross`)."""
    p = np.atleast_2d(np.asarray(p, dtype=float))[:, None, :]
    q = np.atleast_2d(np.asarray(q, dtype=float))[None, :, :]
    return segments_cross(p[..., 0:2], p[..., 2:4], q[..., 0:2], q[..., 2:4])


def segment_segment_distance(p: Segments, q: Segments) -> Array:
    """(N, M) minimum distance between segments p[i] and q[j], metres (0 if they cross)."""
    p = np.atleast_2d(np.asarray(p, dtype=float))
    q = np.atleast_2d(np.asarray(q, dtype=float))
    d = np.minimum.reduce(
        [
            point_segment_distance(p[:, 0:2], q),
            point_segment_distance(p[:, 2:4], q),
            point_segment_distance(q[:, 0:2], p).T,
            point_segment_distance(q[:, 2:4], p).T,
        ]
    )
    return np.where(segments_intersect(p, q), 0.0, d)


def box_segments(center: Array, size: Array, yaw: float) -> Segments:
    """The four edges (4, 4) of a rectangle of ``size`` (length x, width y) at ``center``."""
    hx, hy = 0.5 * size[0], 0.5 * size[1]
    corners = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]]) @ rot_z(yaw)[:2, :2].T
    corners += np.asarray(center, dtype=float)
    return np.hstack([corners, np.roll(corners, -1, axis=0)])


def segment_samples(a: Points2, b: Points2, step: float) -> tuple[Points2, NDArray[np.intp]]:
    """Points along the segments a[i]-b[i] (N, 2), both ends included, at most ``step`` metres
    apart: (S, 2) samples, segment by segment, and (N,) how many each segment has (>= 2)."""
    delta = b - a
    counts = np.ceil(np.hypot(delta[:, 0], delta[:, 1]) / step).astype(np.intp) + 1
    np.maximum(counts, 2, out=counts)
    first = np.cumsum(counts) - counts
    owner = np.repeat(np.arange(len(a)), counts)
    t = (np.arange(len(owner)) - first[owner]) / (counts[owner] - 1)
    return a[owner] + delta[owner] * t[:, None], counts


def complex_points(points: Points2) -> NDArray[np.complex128]:
    """(N,) points (N, 2) metres as complex numbers x + iy (a view when they are contiguous
    floats). Hot paths gather and combine these: numpy gathers a 1-D array of N values many
    times faster than N rows of an (N, 2) array."""
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
    return p.view(np.complex128)[:, 0]
