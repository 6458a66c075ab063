"""AprilLoc: the robot's planar pose from wall AprilTags seen by the head camera.

For evaluation only (paper §2.2, Fig. 2): the tags' world poses are surveyed (the
scenario's ``world.tags``), so each detected tag tells where the camera is, and through
the InnerModel's ``base_link -> camera_optical_frame`` where the base is. The estimate is
compared with the belief and never fed back into it.

Why a planar solve and not one tag's ``solvePnP``: a single square seen nearly head-on
leaves its tilt ambiguous (IPPE's two solutions), which turns into a yaw error of up to
0.17 rad at 1.5 m (see :func:`robocog.perception.tags.detect_tags`). The robot stands on the floor,
so the camera's height, roll and pitch are known from the URDF and head joints; only
x, y and yaw are free. :func:`estimate_base_pose` therefore takes both of each tag's
IPPE poses as starting points only, and minimises the reprojection error of every corner
of every usable tag over (x, y, yaw) by Gauss-Newton. The planar constraint does not
remove the ambiguity of a lone small tag: near head-on, orbiting the tag changes its
image only by foreshortening, so two poses a metre apart can fit within the pixel noise.
An estimate is therefore refused when another start converges to a clearly different pose
whose cost is within ``ambiguity_chi2`` pixel variances of the best, and when its
covariance (Gauss-Newton, scaled by a pixel noise and the fit's own residual) is wider
than ``max_position_std_m`` / ``max_yaw_std_rad``.

Calibration: ``cv2.aruco``'s AprilTag corner refinement reports corners in the pixel-edge
convention, half a pixel right of and below OpenCV's pixel-centre convention that the
camera matrix uses (a synthetic tag whose black square spans pixels 10..89 is reported at
10 and 90, not 9.5 and 89.5). With the camera height fixed, a tag seen half a pixel low is
a tag seen closer: 1-2 % of the range. ``corner_offset_px`` takes it off.

Frames: tags as in :mod:`robocog.perception.tags` (z out of the face, y up, x right for a viewer);
``wall_tag_pose`` reproduces the simulator's placement of a scenario's tag. Metres,
radians, pixels.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from robocog.geometry import (
    Array,
    Mat4,
    Pose2,
    invert_transform,
    make_transform,
    matrix_to_pose2,
    pose2_to_matrix,
    wrap_angle,
)
from robocog.perception.tags import Detection, tag_object_points

TAG_STANDOFF_M = 0.001  # the simulator draws a wall tag this far in front of its position


def wall_tag_pose(position: Sequence[float], yaw: float) -> Mat4:
    """world_T_tag (4x4) of an upright wall tag centred at ``position`` facing ``yaw``.

    The tag's z is the horizontal facing direction, its y world up, x = y cross z.
    """
    z_axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    y_axis = np.array([0.0, 0.0, 1.0])
    centre = np.asarray(position, dtype=float) + TAG_STANDOFF_M * z_axis
    return make_transform(np.column_stack([np.cross(y_axis, z_axis), y_axis, z_axis]), centre)


@dataclass(frozen=True)
class TagMap:
    """Surveyed tags: world_T_tag (4x4) and black-square side (m) by id."""

    world_T_tag: dict[int, Mat4]
    size_m: dict[int, float]

    @classmethod
    def from_specs(cls, tags: Iterable[object]) -> TagMap:
        """From scenario ``TagSpec``-like objects (``id``, ``position``, ``yaw``, ``size``)."""
        poses: dict[int, Mat4] = {}
        sizes: dict[int, float] = {}
        for tag in tags:
            tag_id = int(tag.id)  # type: ignore[attr-defined]
            poses[tag_id] = wall_tag_pose(tag.position, float(tag.yaw))  # type: ignore[attr-defined]
            sizes[tag_id] = float(tag.size)  # type: ignore[attr-defined]
        return cls(poses, sizes)

    def corners_world(self, tag_id: int) -> Array:
        """(4, 3) the tag's corners in the world, in detection order, metres."""
        corners = tag_object_points(self.size_m[tag_id])
        transform = self.world_T_tag[tag_id]
        return corners @ transform[:3, :3].T + transform[:3, 3]


@dataclass(frozen=True)
class TagPoseEstimate:
    """The base's planar pose from tags.

    pose: (3,) x, y, yaw of base_link in the world. cov: (3, 3). tags: ids used.
    rms_px: reprojection error of the fit. distance_m: mean camera-to-tag distance.
    """

    pose: Pose2
    cov: Array
    tags: tuple[int, ...]
    rms_px: float
    distance_m: float


@dataclass(frozen=True)
class AprilLocConfig:
    """Which detections count, and the pixel noise behind the covariance."""

    max_distance_m: float = 4.0
    min_tag_pixels: float = 14.0
    max_reprojection_px: float = 2.0
    pixel_std: float = 0.5
    iterations: int = 10
    ambiguity_chi2: float = 9.0  # a distinct fit this close (in pixel variances) is a rival
    max_position_std_m: float = 0.03
    max_yaw_std_rad: float = 0.05
    corner_offset_px: float = 0.5  # subtracted from detected corners (see module docstring)


def usable_detections(
    detections: Sequence[Detection], tag_map: TagMap, config: AprilLocConfig
) -> list[Detection]:
    """Detections of surveyed tags, near enough and large enough in the image."""
    kept = []
    for detection in detections:
        if detection.id not in tag_map.world_T_tag:
            continue
        distance = float(np.linalg.norm(detection.camera_T_tag[:3, 3]))
        side = float(
            np.mean(np.linalg.norm(detection.corners - np.roll(detection.corners, 1, 0), axis=1))
        )
        if distance <= config.max_distance_m and side >= config.min_tag_pixels:
            kept.append(detection)
    return kept


def estimate_base_pose(
    detections: Sequence[Detection],
    tag_map: TagMap,
    base_T_camera: Mat4,
    camera_matrix: Array,
    config: AprilLocConfig | None = None,
) -> TagPoseEstimate | None:
    """The planar base pose that best reprojects every usable tag's corners, or None.

    detections: from :func:`robocog.perception.tags.detect_tags` on the image. base_T_camera: 4x4,
    the optical frame in base_link (from the InnerModel, head joints included).
    camera_matrix: (3, 3) pinhole K, pixels. None when no detection is usable or the
    best fit's RMS reprojection error exceeds ``config.max_reprojection_px``.
    """
    config = config or AprilLocConfig()
    kept = usable_detections(detections, tag_map, config)
    if not kept:
        return None
    corners = [d.corners - config.corner_offset_px for d in kept]
    world = np.vstack([tag_map.corners_world(d.id) for d in kept])
    pixels = np.vstack(corners).reshape(-1)
    camera_T_base = invert_transform(base_T_camera)
    fits: list[tuple[float, Pose2, Array]] = []
    for detection, pixel_corners in zip(kept, corners, strict=True):
        for camera_T_tag in _square_poses(detection, pixel_corners, tag_map, camera_matrix):
            world_T_base = (
                tag_map.world_T_tag[detection.id] @ invert_transform(camera_T_tag) @ camera_T_base
            )
            pose, cost, jacobian = _gauss_newton(
                matrix_to_pose2(world_T_base), world, pixels, base_T_camera, camera_matrix, config
            )
            fits.append((cost, pose, jacobian))
    fits = [fit for fit in fits if np.isfinite(fit[0])]
    if not fits:
        return None
    cost, pose, jacobian = min(fits, key=lambda fit: fit[0])
    rms = float(np.sqrt(cost / (pixels.size / 2)))
    if rms > config.max_reprojection_px or _ambiguous(pose, cost, fits, config):
        return None
    scale = max(config.pixel_std, rms) ** 2
    cov = scale * np.linalg.pinv(jacobian.T @ jacobian)
    cov = 0.5 * (cov + cov.T)
    position_std = float(np.sqrt(max(np.linalg.eigvalsh(cov[:2, :2]).max(), 0.0)))
    if position_std > config.max_position_std_m or np.sqrt(cov[2, 2]) > config.max_yaw_std_rad:
        return None
    distance = float(np.mean([np.linalg.norm(d.camera_T_tag[:3, 3]) for d in kept]))
    return TagPoseEstimate(pose, cov, tuple(d.id for d in kept), rms, distance)


def _square_poses(
    detection: Detection, corners: Array, tag_map: TagMap, camera_matrix: Array
) -> list[Mat4]:
    """Both camera_T_tag poses IPPE allows for one tag's corners (4, 2), and the detection's."""
    count, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        tag_object_points(tag_map.size_m[detection.id]),
        corners,
        np.asarray(camera_matrix, dtype=float),
        np.zeros(5),
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    poses = [detection.camera_T_tag]
    for index in range(count):
        rotation = np.asarray(cv2.Rodrigues(rvecs[index])[0], dtype=float)
        poses.append(make_transform(rotation, np.asarray(tvecs[index], dtype=float).ravel()))
    return poses


def _ambiguous(
    best: Pose2, best_cost: float, fits: list[tuple[float, Pose2, Array]], config: AprilLocConfig
) -> bool:
    """Whether a clearly different pose fits the corners about as well as the best."""
    margin = config.ambiguity_chi2 * config.pixel_std**2
    for cost, pose, _ in fits:
        turned = abs(float(wrap_angle(pose[2] - best[2])))
        apart = float(np.hypot(*(pose[:2] - best[:2]))) > 0.05 or turned > 0.03
        if apart and cost - best_cost < margin:
            return True
    return False


def project(
    pose: Pose2, world_points: Array, base_T_camera: Mat4, camera_matrix: Array
) -> Array:
    """(N, 2) pixels of world points (N, 3) for a base at planar ``pose``; NaN behind."""
    camera_T_world = invert_transform(pose2_to_matrix(pose) @ base_T_camera)
    in_camera = world_points @ camera_T_world[:3, :3].T + camera_T_world[:3, 3]
    depth = np.where(in_camera[:, 2] > 1e-6, in_camera[:, 2], np.nan)
    homogeneous = in_camera @ np.asarray(camera_matrix).T
    return homogeneous[:, :2] / depth[:, None]


def _gauss_newton(
    pose: Pose2,
    world: Array,
    pixels: Array,
    base_T_camera: Mat4,
    camera_matrix: Array,
    config: AprilLocConfig,
) -> tuple[Pose2, float, Array]:
    """Minimise the summed squared reprojection error over (x, y, yaw) from ``pose``."""
    steps = np.diag([1e-5, 1e-5, 1e-5])

    def residual(candidate: Pose2) -> Array:
        return project(candidate, world, base_T_camera, camera_matrix).reshape(-1) - pixels

    pose = np.asarray(pose, dtype=float).copy()
    current = residual(pose)
    jacobian = np.zeros((pixels.size, 3))
    for _ in range(config.iterations):
        if not np.all(np.isfinite(current)):
            return pose, np.inf, jacobian
        jacobian = np.column_stack(
            [(residual(pose + step) - current) / step[i] for i, step in enumerate(steps)]
        )
        update = np.linalg.lstsq(jacobian, -current, rcond=None)[0]
        candidate = pose + update
        candidate[2] = wrap_angle(candidate[2])
        trial = residual(candidate)
        if not np.all(np.isfinite(trial)) or trial @ trial > current @ current:
            break
        pose, current = candidate, trial
        if np.linalg.norm(update[:2]) < 1e-6 and abs(update[2]) < 1e-7:
            break
    return pose, float(current @ current), jacobian
