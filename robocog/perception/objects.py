"""Markerless detection of a known object on a table from one RGBD image (issue #10).

The paper calls markerless servoing "the next challenge": the cup carries no tag. What the
robot knows of it is its shape (an upright cylinder), its size and its colour; what it knows
of the table is its height (the map). From one head-camera image this module finds it:

1. every depth pixel (on a stride) is back-projected and mapped into ``base_link`` through
   the camera pose the caller read from the InnerModel;
2. the table's plane is fitted to the points near the table's known height (RANSAC over
   near-horizontal planes, then least squares on the inliers): the map gives the height
   roughly, the depth gives it exactly, under whatever the head's calibration does;
3. the points above the plane whose colour (chromaticity, so shading does not matter) is
   the object's, and no higher than the object plus a margin, are kept;
4. they are grouped into clusters on a 1 cm grid in the plane (connected components);
5. each cluster is scored against the model: a circle of the known radius is fitted to its
   points in the plane (Gauss-Newton; the camera sees the near half of the cylinder, and the
   fit puts the centre behind that surface), its height and residual are compared with the
   model's. The best cluster gives the object's pose and a confidence in [0, 1]. Only the
   side's points are fitted: the top face lies inside the circle and would pull the centre
   toward the camera (in the unit test's renders the side fit is within 1 mm).

Pure numpy/scipy: the caller supplies the image, K, ``base_T_camera`` and the table height.
Frames: ``base_link`` (x forward, y left, z up), metres; the object's pose is its centre
(the cylinder's axis at half its height) with the table's normal as its axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from robocog.geometry import Array, Mat4

STRIDE = 2  # pixels between back-projected samples
PLANE_BAND_M = 0.12  # table points are looked for this far from its known height
PLANE_INLIER_M = 0.006
RANSAC_ITERATIONS = 60
MIN_NORMAL_Z = 0.97  # a table top is horizontal within about 14 deg
ABOVE_MIN_M = 0.006  # object points are at least this far above the plane
CHROMA_TOLERANCE = 0.12  # max distance in normalised rgb between a point and the model
GRID_M = 0.01  # cluster grid in the plane
MIN_POINTS = 15


@dataclass(frozen=True)
class ObjectEstimate:
    """Where the object is: ``position`` (3,) its centre in ``base_link``, metres;
    ``confidence`` in [0, 1]; ``points`` used; ``residual_m`` RMS of the circle fit;
    ``height_m`` seen top above the plane; ``bottom_m`` lowest point above the plane (about
    0 when standing on the table, more when lifted); ``plane_z`` the table's height at the
    object (m, base_link); ``plane_normal`` (3,)."""

    position: Array
    confidence: float
    points: int
    residual_m: float
    height_m: float
    bottom_m: float
    plane_z: float
    plane_normal: Array

    def as_dict(self) -> dict[str, object]:
        return {
            "position": [round(float(v), 5) for v in self.position],
            "confidence": round(self.confidence, 4),
            "points": self.points,
            "residual_m": round(self.residual_m, 5),
            "height_m": round(self.height_m, 4),
            "bottom_m": round(self.bottom_m, 4),
            "plane_z": round(self.plane_z, 4),
        }


def back_project(depth_m: NDArray[np.float32], K: Array, base_T_camera: Mat4,
                 stride: int = STRIDE) -> tuple[Array, NDArray[np.intp], NDArray[np.intp]]:
    """(N, 3) base_link points of the finite depth pixels on a ``stride`` grid, with their
    rows and columns. Depth is along the optical axis (OpenCV optical frame)."""
    rows, cols = np.mgrid[0:depth_m.shape[0]:stride, 0:depth_m.shape[1]:stride]
    z = depth_m[rows, cols].astype(float)
    valid = np.isfinite(z) & (z > 0.0)
    rows, cols, z = rows[valid], cols[valid], z[valid]
    x = (cols - K[0, 2]) / K[0, 0] * z
    y = (rows - K[1, 2]) / K[1, 1] * z
    camera = np.column_stack([x, y, z])
    points = camera @ base_T_camera[:3, :3].T + base_T_camera[:3, 3]
    return points, rows, cols


def fit_table_plane(points: Array, table_height: float,
                    rng: np.random.Generator | None = None) -> tuple[Array, float, int] | None:
    """(unit normal (3,) pointing up, offset d with n.p = d, inliers) of the horizontal plane
    with most points within PLANE_INLIER_M, among the points within PLANE_BAND_M of
    ``table_height``; None when there is no such plane."""
    band = points[np.abs(points[:, 2] - table_height) < PLANE_BAND_M]
    if len(band) < 50:
        return None
    rng = rng or np.random.default_rng(0)
    best: tuple[Array, float, int] | None = None
    for _ in range(RANSAC_ITERATIONS):
        sample = band[rng.choice(len(band), 3, replace=False)]
        normal = np.cross(sample[1] - sample[0], sample[2] - sample[0])
        norm = np.linalg.norm(normal)
        if norm < 1e-9:
            continue
        normal = normal / norm
        if normal[2] < 0.0:
            normal = -normal
        if normal[2] < MIN_NORMAL_Z:
            continue
        d = float(normal @ sample[0])
        count = int(np.count_nonzero(np.abs(band @ normal - d) < PLANE_INLIER_M))
        if best is None or count > best[2]:
            best = (normal, d, count)
    if best is None:
        return None
    normal, d, _ = best
    inliers = band[np.abs(band @ normal - d) < PLANE_INLIER_M]
    centre = inliers.mean(axis=0)
    _, _, vt = np.linalg.svd(inliers - centre, full_matrices=False)
    normal = vt[2] if vt[2][2] > 0 else -vt[2]
    return normal, float(normal @ centre), len(inliers)


def chroma(rgb: NDArray[np.uint8] | Array) -> Array:
    """Normalised rgb (r, g, b) / (r + g + b) of (..., 3) colours: shading-invariant."""
    values = np.asarray(rgb, dtype=float)
    return values / np.maximum(values.sum(axis=-1, keepdims=True), 1e-6)


def fit_circle(xy: Array, radius: float, start: Array, iterations: int = 15) -> tuple[Array, float]:
    """Centre (2,) of the circle of known ``radius`` through points ``xy`` (N, 2), by
    Gauss-Newton on the radial residuals from ``start``; and the RMS residual (m)."""
    centre = np.asarray(start, dtype=float).copy()
    for _ in range(iterations):
        offset = xy - centre
        distance = np.maximum(np.linalg.norm(offset, axis=1), 1e-9)
        residual = distance - radius
        jacobian = -offset / distance[:, None]
        step, *_ = np.linalg.lstsq(jacobian, -residual, rcond=None)
        centre += step
        if np.linalg.norm(step) < 1e-6:
            break
    distance = np.linalg.norm(xy - centre, axis=1)
    return centre, float(np.sqrt(np.mean((distance - radius) ** 2)))


def detect_object(
    rgb: NDArray[np.uint8],
    depth_m: NDArray[np.float32],
    K: Array,
    base_T_camera: Mat4,
    *,
    radius: float,
    height: float,
    color: tuple[float, float, float],
    table_height: float,
    near: Array | None = None,
    near_radius_m: float = 0.5,
) -> ObjectEstimate | None:
    """The known cylinder on the table in one image (see the module docstring), or None.

    rgb (H, W, 3), depth_m (H, W) metres, K 3x3, base_T_camera: the optical frame in
    base_link. radius, height: the object's (m); color: (r, g, b) 0-1; table_height: the
    map's table height (m, the floor is z = 0 of base_link). ``near`` (3,) base_link: only
    clusters within ``near_radius_m`` of it (in the plane) count.
    """
    points, rows, cols = back_project(depth_m, K, base_T_camera)
    if len(points) < 50:
        return None
    plane = fit_table_plane(points, table_height)
    if plane is None:
        return None
    normal, d, _ = plane
    above = points @ normal - d
    wanted = chroma(np.asarray(color)[None, :])[0]
    colours = chroma(rgb[rows, cols])
    bright = rgb[rows, cols].astype(float).sum(axis=1) > 60.0
    match = (
        (above > ABOVE_MIN_M) & (above < height + 0.25) & bright
        & (np.linalg.norm(colours - wanted, axis=1) < CHROMA_TOLERANCE)
    )
    if np.count_nonzero(match) < MIN_POINTS:
        return None
    candidates, heights = points[match], above[match]
    # plane coordinates: drop the normal's component
    u = np.cross(normal, [0.0, 1.0, 0.0]) if abs(normal[1]) < 0.9 else np.cross(normal, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    planar = np.column_stack([candidates @ u, candidates @ v])
    if near is not None:
        near_planar = np.array([np.asarray(near) @ u, np.asarray(near) @ v])
        keep = np.linalg.norm(planar - near_planar, axis=1) < near_radius_m
        candidates, heights, planar = candidates[keep], heights[keep], planar[keep]
        if len(planar) < MIN_POINTS:
            return None
    low = planar.min(axis=0)
    cells = np.floor((planar - low) / GRID_M).astype(int)
    grid = np.zeros(cells.max(axis=0) + 1, dtype=bool)
    grid[cells[:, 0], cells[:, 1]] = True
    labels, count = ndimage.label(grid, structure=np.ones((3, 3)))
    point_labels = labels[cells[:, 0], cells[:, 1]]
    camera_planar = np.array([base_T_camera[:3, 3] @ u, base_T_camera[:3, 3] @ v])
    best: ObjectEstimate | None = None
    for label in range(1, count + 1):
        members = point_labels == label
        if np.count_nonzero(members) < MIN_POINTS:
            continue
        xy, h = planar[members], heights[members]
        mean = xy.mean(axis=0)
        away = mean - camera_planar
        away /= max(np.linalg.norm(away), 1e-9)
        top, bottom = float(np.percentile(h, 98)), float(np.percentile(h, 2))
        side = h < top - 0.006  # the top face lies inside the circle: fit the side only
        fit_xy = xy[side] if np.count_nonzero(side) >= MIN_POINTS else xy
        centre, residual = fit_circle(fit_xy, radius, mean + 0.5 * radius * away)
        extent = float(np.max(np.linalg.norm(xy - centre, axis=1)))
        size_score = float(np.exp(-(((top - bottom) - height) / (0.25 * height)) ** 2))
        fit_score = float(np.exp(-((residual / 0.004) ** 2)))
        extent_score = 1.0 if extent < radius + 0.015 else float(np.exp(-((extent - radius) / 0.02) ** 2))
        count_score = min(1.0, np.count_nonzero(members) / 150.0)
        confidence = size_score * fit_score * extent_score * count_score
        centre_height = top - 0.5 * height  # the top is seen whole; the bottom edge is not
        position = centre[0] * u + centre[1] * v + (d + centre_height) * normal
        estimate = ObjectEstimate(
            position=position,
            confidence=float(confidence),
            points=int(np.count_nonzero(members)),
            residual_m=residual,
            height_m=top,
            bottom_m=bottom,
            plane_z=float((d - normal[0] * position[0] - normal[1] * position[1]) / normal[2]),
            plane_normal=normal,
        )
        if best is None or estimate.confidence > best.confidence:
            best = estimate
    return best
